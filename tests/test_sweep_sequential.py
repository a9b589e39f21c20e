"""A sequential sweep (smva sweep --sequential, evaluation.rounds) on fake environments and fake policies whose
success depends on the model: it stops where the replay of its own rollouts decides, resumes to the same
decision, records its design, refuses bad input before writing, and `smva stats` knows it stopped early.

The fakes stand in for the simulator and for a loaded checkpoint only; the grid, the rounds, the store and the
sequential test (analysis.sequential) are the real ones.
"""

import sys

import numpy as np
import pytest
from helpers.fake_env import fake_sweep

from smolmamba_cli.analysis.sequential import replay
from smolmamba_cli.evaluation import sim_gate, sweep
from smolmamba_cli.evaluation.spec import Sequential, SweepSpec
from smolmamba_cli.results.store import Store

SUITE, TASKS, HORIZONS, TRIALS, ALPHA = "libero_goal", tuple(range(10)), (1, 2), 6, 0.05
SKILL = {"B0": 0.2, "M1": 0.9}  # the chance that a model's second action of a chunk succeeds


def threshold(task_id: int, trial: int) -> float:
    """What an action must exceed to succeed in this scene: one draw per task and init state, shared by both
    models, as common random numbers are."""
    return float(np.random.default_rng([task_id, trial]).random())


class SkillEnv:
    """Stands in for a LIBERO env: a step succeeds when the action's first coordinate exceeds the scene's
    threshold."""

    def __init__(self, task):
        self.task, self.trial = task, None

    def reset_to(self, k, seed=None):
        self.trial = k
        return {"trial": k}

    def step(self, action):
        done = bool(action[0] > threshold(self.task.task_id, self.trial))
        return {"trial": self.trial}, float(done), done, False, {"is_success": done}

    def close(self):
        pass


class SkillPool:
    def get(self, task, camera_size, n):
        return [SkillEnv(task) for _ in range(n)]

    def close(self):
        pass


class SkillPolicy:
    """Stands in for a loaded checkpoint: each chunk's first action never succeeds and its second action is the
    model's skill. So at N=1 (only first actions run) no model ever succeeds and the cell stays undecided; at
    N=2 the candidate wins most scenes the baseline loses."""

    chunk_size, noise_shape = 4, (4, 7)

    def __init__(self, label, calls):
        self.label, self.calls = label, calls

    def __call__(self, batch, noise):
        self.calls.append((self.label, tuple(obs["trial"] for obs in batch)))
        chunk = np.zeros((len(batch), self.chunk_size, 7), np.float32)
        chunk[:, 1, 0] = SKILL[self.label]
        return chunk


@pytest.fixture
def checkpoints(tiny_b0_m1):
    return tiny_b0_m1


@pytest.fixture
def calls(monkeypatch):
    log = []
    fake_sweep(monkeypatch, lambda label: SkillPolicy(label, log), SkillPool)
    monkeypatch.setattr(sim_gate, "gate", lambda *args, **kwargs: sim_gate.PASS)
    return log


def spec(checkpoints, **design) -> SweepSpec:
    return SweepSpec(
        checkpoints=checkpoints,
        suites=[SUITE],
        task_ids=TASKS,
        horizons=HORIZONS,
        trials=TRIALS,
        max_steps=3,
        device="cpu",
        sim_check=sim_gate.PASS,  # as the CLI's sweeps record it (the check is faked)
        sequential=Sequential(**({"alpha": ALPHA} | design)),
    )


def key(r) -> tuple:
    return r.model, r.seed, r.suite, r.task_id, r.horizon, r.trial


def test_a_sequential_sweep_stops_where_the_replay_of_its_rollouts_decides(checkpoints, calls, tmp_path):
    with Store(tmp_path / "s.db") as store:
        summary = sweep.run_sweep(store, spec(checkpoints))
        records = store.records()
        (design,) = store.sequential_designs()
    rep = replay(records, "B0", "M1", alpha=ALPHA, planned_trials=TRIALS)  # analysis.sequential, on its own
    decided, undecided = rep.cells[(None, 2)], rep.cells[(None, 1)]
    assert decided.decision == "candidate" and 1 < decided.round < TRIALS  # stopped early, not at once
    assert undecided.decision == "undecided" and undecided.round is None
    stored = {h: {r.trial for r in records if r.horizon == h} for h in HORIZONS}
    # N=2 stopped after the round the replay decides at; N=1 went on to --trials.
    assert stored == {2: set(range(decided.round)), 1: set(range(TRIALS))}
    assert len(records) == 2 * len(TASKS) * (TRIALS + decided.round) == summary.ran < summary.total
    assert summary.sequential == rep
    # Every policy call was one round's: trial k of one task, never a batch of trials.
    assert {len(trials) for _, trials in calls} == {1}
    assert (design.test, design.alpha, design.baseline, design.candidate, design.by_suite) == (
        "paired",
        ALPHA,
        "B0",
        "M1",
        False,
    )
    assert (design.trials, design.rounds, design.runs) == (TRIALS, TRIALS, [["B0", 1], ["M1", 1]])
    assert (design.suites, design.task_ids, design.horizons) == ([SUITE], list(TASKS), list(HORIZONS))
    assert summary.design == design


def test_a_sweep_decided_everywhere_stops_its_rounds(checkpoints, calls, tmp_path):
    """With only N=2 in the grid, no cell is left once it is decided: the rounds stop there."""
    with Store(tmp_path / "s.db") as store:
        summary = sweep.run_sweep(store, dataclass_replace(spec(checkpoints), horizons=(2,)))
        (design,) = store.sequential_designs()
        trials = {r.trial for r in store.records()}
    ((cell, result),) = summary.sequential.cells.items()
    assert result.decision == "candidate" and design.rounds == result.round < TRIALS
    assert trials == set(range(result.round))


def test_by_suite_stops_each_suite_and_horizon_where_the_replay_decides(checkpoints, calls, tmp_path):
    suites = (SUITE, "libero_10")
    with Store(tmp_path / "s.db") as store:
        summary = sweep.run_sweep(store, dataclass_replace(spec(checkpoints, by_suite=True), suites=suites))
        records = store.records()
        (design,) = store.sequential_designs()
    rep = replay(records, "B0", "M1", alpha=ALPHA, by_suite=True, planned_trials=TRIALS)
    assert set(rep.cells) == {(s, h) for s in suites for h in HORIZONS} and summary.sequential == rep
    for (suite, horizon), result in rep.cells.items():
        ran = {r.trial for r in records if (r.suite, r.horizon) == (suite, horizon)}
        assert ran == set(range(result.round or TRIALS))
        assert result.decision == ("candidate" if horizon == 2 else "undecided")
        assert (result.round is None) == (horizon == 1)
    assert design.by_suite and design.suites == list(suites)


def dataclass_replace(obj, **changes):
    import dataclasses

    return dataclasses.replace(obj, **changes)


@pytest.mark.parametrize("stop_after", [1, 23, 41, 77])
def test_a_resumed_sequential_sweep_reaches_the_uninterrupted_decision(checkpoints, calls, tmp_path, stop_after):
    with Store(tmp_path / "whole.db") as store:
        whole = sweep.run_sweep(store, spec(checkpoints))
        expected = sorted(map(key, store.records()))
    ran = []

    def interrupt(record, _stored):  # Ctrl-C after this many stored rollouts
        ran.append(record)
        if len(ran) == stop_after:
            raise KeyboardInterrupt

    with Store(tmp_path / "resumed.db") as store:
        with pytest.raises(KeyboardInterrupt):
            sweep.run_sweep(store, spec(checkpoints), on_rollout=interrupt)
        resumed = sweep.run_sweep(store, spec(checkpoints))
        assert sorted(map(key, store.records())) == expected
        (design,) = store.sequential_designs()
    assert resumed.ran == len(expected) - stop_after
    assert resumed.sequential == whole.sequential and design.rounds == whole.design.rounds


def test_a_paired_design_may_go_on_to_more_trials(checkpoints, calls, tmp_path):
    """The paired test is valid however long it runs: a resume with more --trials continues the undecided cell
    and keeps the decided one stopped."""
    with Store(tmp_path / "s.db") as store:
        first = sweep.run_sweep(store, spec(checkpoints))
        more = sweep.run_sweep(store, dataclass_replace(spec(checkpoints), trials=TRIALS + 2))
        (design,) = store.sequential_designs()
        stored = {h: {r.trial for r in store.records() if r.horizon == h} for h in HORIZONS}
    stop = first.sequential.cells[(None, 2)].round
    unchanged = ("decision", "round", "rollouts_used", "e_value", "p_anytime", "path")
    decided = [first.sequential.cells[(None, 2)], more.sequential.cells[(None, 2)]]
    assert [[getattr(r, f) for f in unchanged] for r in decided] == [[getattr(decided[0], f) for f in unchanged]] * 2
    assert stored == {1: set(range(TRIALS + 2)), 2: set(range(stop))}
    assert (design.trials, design.rounds) == (TRIALS + 2, TRIALS + 2)


def test_a_sequential_design_never_goes_back_to_fewer_trials(checkpoints, calls, tmp_path):
    """Fewer --trials than recorded would hide stored rounds from the replay that decided them: refused, and
    the design and rollouts stay as they were."""
    from smolmamba_cli.errors import ParamError

    with Store(tmp_path / "s.db") as store:
        sweep.run_sweep(store, spec(checkpoints))
        before = (store.records(), store.sequential_designs())
        calls.clear()
        with pytest.raises(ParamError, match=f"trials is {TRIALS - 2}, fewer than the {TRIALS} recorded"):
            sweep.run_sweep(store, dataclass_replace(spec(checkpoints), trials=TRIALS - 2))
        assert (store.records(), store.sequential_designs()) == before
    assert calls == []


# ------------------------------------------------------------------------------------------------ the CLI


def smva(argv, monkeypatch, capsys) -> tuple[int, str, str]:
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", ["smva", *argv])
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    return exc.value.code, out, err


def sweep_argv(checkpoints, db, *extra) -> list[str]:
    grid = ["--suites", SUITE, "--tasks", "0-9", "--horizons", "1,2", "--trials", str(TRIALS), "--max-steps", "3"]
    return ["sweep", "--checkpoints", ",".join(map(str, checkpoints)), *grid, "--db", str(db), *extra]


def test_smva_sweep_sequential_then_stats_knows_it_stopped_early(checkpoints, calls, tmp_path, monkeypatch, capsys):
    db = tmp_path / "s.db"
    code, out, err = smva(sweep_argv(checkpoints, db, "--sequential"), monkeypatch, capsys)
    assert code == 0, err
    with Store(db) as store:
        rep = replay(store.records(), "B0", "M1", alpha=ALPHA, planned_trials=TRIALS)
    stop = rep.cells[(None, 2)].round
    assert f"sequential (M1 vs B0, test paired, alpha 0.05): {TRIALS} of {TRIALS} rounds run" in out
    assert f"N=2 candidate (round {stop}, {rep.cells[(None, 2)].rollouts_used} rollouts)" in out
    assert "a decision rejects that these trained networks" in " ".join(out.split())  # the claim it supports

    code, out, err = smva(["stats", "--db", str(db), "--suites", SUITE], monkeypatch, capsys)
    assert code == 0, err
    assert "stopped early" in err and "biased" in err
    assert out.index("Anytime-valid sequential test") < out.index("success rate (%)")
    assert "Claim networks" in " ".join(out.split())
    code, out, err = smva(["stats", "--db", str(db), "--suites", SUITE, "--json"], monkeypatch, capsys)
    assert code == 0 and "biased" in err


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--sequential", "--alpha", "1.5"], "--alpha must be between 0 and 1"),
        (["--sequential", "--alpha", "0"], "--alpha must be between 0 and 1"),
        (["--sequential", "--test", "bayes"], "--test must be one of paired, step"),
        (["--alpha", "0.1"], "--alpha goes with --sequential"),
        (["--sequential", "--candidate", "M7"], "--candidate M7 is none of the checkpoints' models (B0, M1)"),
        (["--sequential", "--shard", "1/2"], "--shard cannot split a sequential sweep"),
    ],
)
def test_bad_input_is_one_line_and_writes_nothing(checkpoints, calls, tmp_path, monkeypatch, capsys, extra, message):
    db = tmp_path / "s.db"
    code, out, err = smva(sweep_argv(checkpoints, db, *extra), monkeypatch, capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not db.exists() and calls == []


def test_one_model_is_refused(checkpoints, calls, tmp_path, monkeypatch, capsys):
    db = tmp_path / "s.db"
    argv = sweep_argv(checkpoints[:1], db, "--sequential")
    code, out, err = smva(argv, monkeypatch, capsys)
    assert code == 2 and "--sequential compares two models: the checkpoints are all B0" in err, err
    assert len(err.strip().splitlines()) == 1 and not db.exists() and calls == []


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--sequential", "--alpha", "0.1"], "differs in alpha 0.1 (recorded: 0.05)"),
        (["--sequential", "--test", "step"], "differs in test step (recorded: paired)"),
        (["--sequential", "--by-suite"], "differs in by_suite True (recorded: False)"),
        ([], "resume it with --sequential and the same design"),
    ],
)
def test_a_resume_with_another_design_is_refused(checkpoints, calls, tmp_path, monkeypatch, capsys, extra, message):
    db = tmp_path / "s.db"
    ran = []

    def interrupt(record, _stored):  # Ctrl-C in the third round
        ran.append(record)
        if len(ran) == 90:
            raise KeyboardInterrupt

    with Store(db) as store, pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(store, spec(checkpoints), on_rollout=interrupt)
    with Store(db) as store:
        before = (store.records(), store.sequential_designs(), store.runs(), store.protocols())
    calls.clear()
    code, out, err = smva(sweep_argv(checkpoints, db, *extra), monkeypatch, capsys)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert "B0 seed 1 was swept sequentially (design 1: test paired, alpha 0.05, M1 vs B0)" in err
    with Store(db) as store:
        assert (store.records(), store.sequential_designs(), store.runs(), store.protocols()) == before
    assert calls == []


def test_a_step_sweep_stops_where_the_replay_of_its_rollouts_decides(checkpoints, calls, tmp_path, monkeypatch, capsys):
    """STEP (unpaired, through its package) in the rounds. At --alpha 0.1 one cell's two sides use a shipped
    policy at 0.05; 21 trials of 10 tasks plan 210 pairs, so the 500-pair policy. `smva stats --sequential`
    sizes it by the recorded plan too, not by the pairs stored when the sweep stopped (which the 200-pair
    policy would fit, and with it STEP decides round 5 of these rollouts, not 7)."""
    pytest.importorskip("sequentialized_barnard_tests")
    monkeypatch.setitem(SKILL, "B0", 0.5)  # a smaller effect: a few rounds to decide
    monkeypatch.setitem(SKILL, "M1", 0.8)
    db, trials = tmp_path / "s.db", 21
    with Store(db) as store:
        design = spec(checkpoints, test="step", alpha=0.1)
        summary = sweep.run_sweep(store, dataclass_replace(design, horizons=(2,), trials=trials))
        records = store.records()
    rep = replay(records, "B0", "M1", alpha=0.1, test="step", planned_trials=trials)
    (result,) = rep.cells.values()
    assert result.decision == "candidate" and result.round == 7 and summary.sequential == rep
    assert {r.trial for r in records} == set(range(result.round)) and summary.design.rounds == result.round

    argv = ["stats", "--db", str(db), "--suites", SUITE, "--sequential", "--test", "step", "--alpha", "0.1"]
    code, out, err = smva([*argv, "--json"], monkeypatch, capsys)
    assert code == 0, err
    assert f'"round": {result.round},' in out
