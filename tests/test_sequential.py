"""analysis.sequential: the paired e-process checked against its definition, its error rates under
peeking after every round checked by simulating many sweeps, the replay of stored rollouts (what a
sequential sweep stops on), STEP through its package, and the CLI (smva stats/power --sequential)."""

from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest
from helpers.cli import smva
from helpers.records import make_records
from scipy import integrate
from scipy.stats import beta as beta_dist

from smolmamba_cli.analysis.inference import holm
from smolmamba_cli.analysis.sequential import (
    PRIOR,
    SEED_PRIOR,
    claim_decisions,
    claim_rejections,
    log_e_value,
    mcnemar_p,
    paired_decisions,
    replay,
    seed_units,
    simulate,
    simulate_outcomes,
)
from smolmamba_cli.errors import UserError

ALPHA = 0.05
SWEEPS = 10_000  # per scenario: the issue asks for at least 10,000 simulated sweeps


@pytest.mark.parametrize("b,c", [(0, 0), (3, 9), (40, 25), (193, 283)])
def test_e_value_is_the_mixture_likelihood_ratio(b, c):
    """E = integral of theta^c (1 - theta)^b over Beta(PRIOR, PRIOR), divided by 2^-(b + c)."""

    def integrand(t):
        return math.exp(c * math.log(t) + b * math.log1p(-t) + (b + c) * math.log(2)) * beta_dist.pdf(t, PRIOR, PRIOR)

    expected, _ = integrate.quad(integrand, 0, 1, points=[c / max(b + c, 1)], limit=200)
    assert math.exp(log_e_value(b, c)) == pytest.approx(expected, rel=1e-6)


def _null_counts(rng, base_rate, base_sd, *, cells=1, sweeps=SWEEPS, tasks=40, seeds=3, rounds=10):
    """(sweeps, cells, rounds) cumulative discordant counts of sweeps where both models share every
    task's rate: the tasks differ (base_sd), the models do not."""
    b, c = zip(
        *(simulate_outcomes(base_rate, 0.0, 0.0, base_sd, tasks, seeds, rounds, sweeps, rng) for _ in range(cells))
    )
    return np.stack(b, axis=1).sum(axis=2), np.stack(c, axis=1).sum(axis=2)


@pytest.mark.parametrize("base_rate,base_sd", [(50, 0), (15, 5), (85, 10), (60, 30)])
def test_type_one_error_with_a_look_after_every_round(base_rate, base_sd):
    rng = np.random.default_rng(base_rate)
    b, c = _null_counts(rng, base_rate, base_sd)
    d = paired_decisions(b, c, ALPHA)
    error = float((d.round[:, 0] >= 0).mean())
    assert error <= ALPHA
    # The same looks with fixed-sample McNemar after every round: the optional stopping the test guards
    # against, and which these simulations are sized to see.
    naive = float((mcnemar_p(b[:, 0], c[:, 0]) <= ALPHA).any(axis=1).mean())
    assert naive > ALPHA


def test_holm_holds_the_family_wise_error():
    """Six cells (horizons, or suites x horizons) with no difference, then with a real one in the first:
    a decision in any cell without a difference counts against the family. Each cell tested alone at
    alpha, the family errs more often than alpha: the correction is needed."""
    rng = np.random.default_rng(7)
    cells = 6
    b, c = _null_counts(rng, 55, 20, cells=cells)
    d = paired_decisions(b, c, ALPHA)
    assert float((d.round >= 0).any(axis=1).mean()) <= ALPHA
    alone = paired_decisions(b.reshape(-1, 1, b.shape[-1]), c.reshape(-1, 1, c.shape[-1]), ALPHA)
    assert float((alone.round.reshape(-1, cells) >= 0).any(axis=1).mean()) > ALPHA

    b[:, 0], c[:, 0] = (n.sum(axis=1) for n in simulate_outcomes(50, 15, 5, 20, 40, 3, 10, SWEEPS, rng))
    d = paired_decisions(b, c, ALPHA)
    assert float((d.round[:, 1:] >= 0).any(axis=1).mean()) <= ALPHA
    assert float((d.sign[:, 0] > 0).mean()) > 0.9  # the real difference is found
    # Holm's adjusted p of the last round is the step-down adjustment of the frozen anytime p-values.
    assert d.p_holm[0].tolist() == pytest.approx(holm(d.p[0, :, -1].tolist()))


def test_a_decided_cell_is_frozen_and_decisions_only_accumulate():
    """After its decision a cell's p and e-value stay, whatever later rounds hold, as a stopped sweep has them."""
    b = np.array([[[0, 0, 0, 0, 30]], [[0, 1, 2, 40, 80]]])  # (families, cells, rounds)
    c = np.array([[[0, 0, 0, 0, 30]], [[30, 60, 90, 90, 90]]])
    d = paired_decisions(b, c, ALPHA)
    assert d.round[:, 0].tolist() == [-1, 0] and d.sign[:, 0].tolist() == [0, 1]
    assert np.all(d.p[1, 0] == d.p[1, 0, 0]) and np.all(d.log_e[1, 0] == d.log_e[1, 0, 0])
    assert d.p[0, 0, -1] == 1.0  # b = c: the mixture is below 1, never evidence


# The review's case (issue 31): 3 horizons, 30 pairs a round. At N=1 the candidate wins 16 discordant pairs
# in round 1 (b=0, c=16: E=32.98, p 0.030), then the baseline catches up; N=50 is decided in round 2, N=25
# in round 2 or 3, and Holm then decides N=1 on its round-1 maximum, when its counts are tied or reversed.
REVIEW_B = {1: [0, 16, 30, 30], 25: [0, 0, 0, 0], 50: [0, 0, 0, 0]}  # cumulative, after each round
REVIEW_C = {1: [16, 16, 16, 16], 50: [10, 30, 50, 70]}
N25_C = {"tied": [4, 30, 50, 70], "reversed": [4, 4, 30, 50]}


@pytest.mark.parametrize("counts", ["tied", "reversed"])
def test_a_decision_takes_the_side_its_maximum_was_built_on(counts):
    c_by = REVIEW_C | {25: N25_C[counts]}
    b, c = (np.array([by[h] for h in (1, 25, 50)]) for by in (REVIEW_B, c_by))
    assert math.exp(log_e_value(0, 16)) == pytest.approx(32.98, abs=0.01)
    d = paired_decisions(b, c, ALPHA)
    at = int(d.round[0])
    assert (
        at == {"tied": 1, "reversed": 2}[counts] and np.sign(c[0, at] - b[0, at]) == {"tied": 0, "reversed": -1}[counts]
    )
    assert d.sign.tolist() == [1, 1, 1] and d.p_holm[0] == pytest.approx(1 / 32.978, rel=1e-3)

    # The same counts as stored rollouts (10 tasks x 3 seeds, pair 3 task + seed): the replay decides N=1 for
    # the candidate, so a sequential sweep (evaluation.rounds stops Replay.decided()) stops it, for that side.
    def success(model, seed, suite, task, horizon, trial):
        pair = 3 * task + seed
        cand_won = np.diff([0, *c_by[horizon]])[trial]
        base_won = np.diff([0, *REVIEW_B[horizon]])[trial]
        return pair < cand_won if model == "M1" else cand_won <= pair < cand_won + base_won

    rep = replay(_grid(success, trials=4, horizons=(1, 25, 50), tasks=range(10), seeds=(0, 1, 2)), "B0", "M1")
    assert rep.decided() == {(None, 1): "candidate", (None, 25): "candidate", (None, 50): "candidate"}
    assert rep.cells[(None, 1)].round == at + 1


# --- the replay of stored rollouts ---------------------------------------------------------------


def _grid(success, trials=10, horizons=(50,), suites=("libero_goal",), tasks=range(20), seeds=(0, 1)):
    return make_records(
        models=("B0", "M1"),
        seeds=seeds,
        suites=suites,
        tasks=tuple(tasks),
        horizons=horizons,
        trials=tuple(range(trials)),
        success=success,
    )


MODELS = {"B0": 0, "M1": 1}


RATES = {"B0": 0.4, "M1": 0.8}


def _coin(model, seed, suite, task, horizon, trial, rates=RATES):
    """Reproducible outcomes: success with the model's rate at horizon 50, 0.6 for both at other horizons."""
    rate = rates[model] if horizon == 50 else 0.6
    return np.random.default_rng([MODELS[model], seed, len(suite), task, horizon, trial]).random() < rate


def test_replay_decides_and_counts_rollouts():
    records = _grid(_coin, horizons=(1, 50))
    rep = replay(records, "B0", "M1")
    n50, n1 = rep.cells[(None, 50)], rep.cells[(None, 1)]
    assert n50.decision == "candidate" and n50.round is not None and n50.round < 10
    assert n50.rollouts_total == 2 * 20 * 2 * 10 and n50.rollouts_used == 2 * 20 * 2 * n50.round
    assert n50.p_holm <= ALPHA < n1.p_holm and n1.decision == "undecided" and n1.round is None
    assert n1.rollouts_used == n1.rollouts_total and len(n1.path) == n1.rounds == 10
    assert [v.round for v in n50.path] == list(range(1, n50.round + 1))
    assert n50.p_anytime == n50.path[-1].p_anytime == pytest.approx(min(1, 1 / max(v.e_value for v in n50.path)))
    swapped = replay(records, "M1", "B0").cells[(None, 50)]
    assert (swapped.decision, swapped.round) == ("baseline", n50.round)


def test_replay_of_the_rounds_a_sweep_ran_stops_where_the_full_replay_does():
    """What a sequential sweep relies on: replaying the rollouts up to any round gives the decisions of
    the full replay for the cells decided by then, and later rounds (run by a fixed sweep) change nothing."""
    records = _grid(_coin, horizons=(1, 50), suites=("libero_goal", "libero_10"))
    full = replay(records, "B0", "M1", by_suite=True)
    decided = {k: r for k, r in full.cells.items() if r.round is not None}
    assert decided
    for k in range(1, 11):
        partial = replay([r for r in records if r.trial < k], "B0", "M1", by_suite=True)
        expected = {key: (r.decision, r.round) for key, r in decided.items() if r.round <= k}
        assert {key: (partial.cells[key].decision, partial.cells[key].round) for key in partial.decided()} == expected
    # A decided cell's later rounds, turned against the candidate, do not reopen it.
    cell, first = next(iter(decided.items()))
    flipped = [
        dataclasses.replace(r, success=r.model == "B0")
        if (r.suite, r.horizon) == cell and r.trial >= first.round
        else r
        for r in records
    ]
    again = replay(flipped, "B0", "M1", by_suite=True).cells[cell]
    assert (again.decision, again.round, again.e_value) == (first.decision, first.round, first.e_value)


def test_replay_needs_two_models_and_a_valid_alpha():
    records = _grid(_coin, trials=2)
    with pytest.raises(UserError, match="two models"):
        replay([r for r in records if r.model == "B0"], "B0", "M1")
    with pytest.raises(UserError, match="alpha must be between 0 and 1"):
        replay(records, "B0", "M1", alpha=1.0)
    with pytest.raises(UserError, match="test must be one of paired, step"):
        replay(records, "B0", "M1", test="sprt")


# --- STEP ------------------------------------------------------------------------------------------


def test_step_decides_on_a_clear_difference_and_repeats():
    pytest.importorskip("sequentialized_barnard_tests")
    records = _grid(lambda m, *key: _coin(m, *key, rates={"B0": 0.2, "M1": 0.9}), trials=4)  # 160 pairs
    rep = replay(records, "B0", "M1", test="step", alpha=0.1)  # two-sided: each side at 0.05, as shipped
    cell = rep.cells[(None, 50)]
    assert cell.decision == "candidate" and cell.round is not None
    assert cell.rollouts_used == 2 * 40 * cell.round and cell.e_value is None and cell.p_anytime is None
    assert replay(records, "B0", "M1", test="step", alpha=0.1) == rep
    assert replay(records, "M1", "B0", test="step", alpha=0.1).cells[(None, 50)].decision == "baseline"
    same = _grid(lambda m, *key: _coin("B0", *key), trials=4)
    assert replay(same, "B0", "M1", test="step", alpha=0.1).cells[(None, 50)].decision == "undecided"


def test_step_sized_by_the_planned_trials_stops_where_the_full_replay_does():
    """A sweep's calls after each round and the replay of its rollouts must use one STEP policy: sized by
    the planned trials, not by the pairs stored so far (160 of 240 would pick the 200-pair policy)."""
    pytest.importorskip("sequentialized_barnard_tests")
    records = _grid(lambda m, *key: _coin(m, *key, rates={"B0": 0.45, "M1": 0.75}), trials=6)
    full = replay(records, "B0", "M1", test="step", alpha=0.1, planned_trials=6).cells[(None, 50)]
    assert full.decision == "candidate" and 1 < full.round < 6
    for k in range(1, 7):
        part = replay([r for r in records if r.trial < k], "B0", "M1", test="step", alpha=0.1, planned_trials=6)
        cell = part.cells[(None, 50)]
        assert (cell.decision, cell.round) == ((full.decision, full.round) if k >= full.round else ("undecided", None))


def test_step_without_a_stored_policy_is_one_line():
    pytest.importorskip("sequentialized_barnard_tests")
    with pytest.raises(UserError, match="no stored policy for 160 pairs at alpha 0.0125") as err:
        replay(_grid(_coin, trials=4, horizons=(1, 50)), "B0", "M1", test="step")
    assert "\n" not in str(err.value) and "synthesize_general_step_policy.py, for n_max 160" in str(err.value)


def test_step_without_the_package_says_how_to_install_it(monkeypatch):
    import builtins

    real_import = builtins.__import__

    def no_step(name, *args, **kwargs):
        if name == "sequentialized_barnard_tests":
            raise ImportError(name)
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_step)
    with pytest.raises(UserError, match=r"needs the sequentialized-barnard-tests package \(pip install"):
        replay(_grid(_coin, trials=2), "B0", "M1", test="step")


# --- planning by simulation --------------------------------------------------------------------------


def test_simulated_power_against_fixed_mcnemar():
    no_effect = simulate(50, 0, task_sd=0, tasks=20, seeds=2, rounds=10, sweeps=4000)
    assert no_effect.power + no_effect.wrong <= ALPHA and no_effect.mcnemar_power <= ALPHA
    sim = simulate(50, 15, task_sd=5, base_sd=10, tasks=20, seeds=2, rounds=20, sweeps=2000)
    assert 0.5 < sim.power <= sim.mcnemar_power and sim.rollouts_budget == 2 * 20 * 2 * 20
    assert sim.rollouts_expected < 0.6 * sim.rollouts_budget  # a clear effect stops early
    assert sim.equal_power_rounds <= 20 and sim.equal_power_rollouts == sim.equal_power_rounds * 80
    assert simulate(50, 15, task_sd=5, base_sd=10, tasks=20, seeds=2, rounds=20, sweeps=2000) == sim
    worse = simulate(50, -15, task_sd=5, base_sd=10, tasks=20, seeds=2, rounds=20, sweeps=2000)
    assert worse.power == pytest.approx(sim.power, abs=0.05) and worse.wrong < 0.01  # decided for the baseline


def test_simulated_sweeps_test_the_holm_family_of_their_cells():
    """A sweep over three horizons where one differs decides that one later than a sweep of it alone would
    (Holm asks p <= alpha / 3 until another cell decides), so it has less power and spends more rollouts;
    the two null cells are decided no more often than alpha allows."""
    design = dict(task_sd=12, base_sd=20, tasks=40, seeds=3, rounds=18, sweeps=2000)
    alone, family = simulate(50, 7.5, **design), simulate(50, 7.5, cells=3, **design)
    assert (alone.cells, family.cells) == (1, 3) and alone.family_error == 0
    assert family.power < alone.power - 0.02 and family.rollouts_expected > alone.rollouts_expected + 150
    assert family.mcnemar_power < alone.mcnemar_power and family.family_error <= ALPHA
    # The whole sweep: the effect's cell until its decision, the null cells mostly to the budget.
    assert family.sweep_rollouts_expected == pytest.approx(
        family.rollouts_expected + 2 * family.rollouts_budget * (1 - family.family_error), rel=0.02
    )


def test_a_network_claim_is_not_an_architecture_claim_under_seed_variance():
    """Equal architectures, each trained network with its own offset (sd 0, 1 and 2.2 points, the example's B0
    spread between seeds at N=1), 40 tasks x 3 seeds x 20 rounds at the example's N=1 baseline rates: the
    networks claim, pooling the seed pairs, rejects more often than alpha once seeds vary; the architecture
    claim, seed pairs as the unit, holds alpha at every spread (with 10 seeds: 3 never decide) and has power
    with enough seeds."""
    design = dict(base_rate=76.4, base_sd=24.9, tasks=40, rounds=20, sweeps=4000)
    networks = [claim_rejections("networks", 0, sd, seeds=3, **design) for sd in (0, 1, 2.2)]
    architecture = [claim_rejections("architecture", 0, sd, seeds=10, **design) for sd in (0, 1, 2.2)]
    assert networks[0] <= ALPHA < networks[2] and networks[0] < networks[1] < networks[2]
    assert max(architecture) <= ALPHA
    assert claim_rejections("architecture", 0, 2.2, seeds=3, **design) == 0  # 3 seed pairs can never reach 1/alpha
    assert claim_rejections("architecture", 7.5, 2.2, seeds=10, **design) > 0.5


def test_the_architecture_claim_counts_seed_pairs():
    """Seed pair i won by the candidate when it won more of its discordant pairs over all its trials."""
    b = np.array([[[[0, 1, 3], [0, 0, 0], [2, 2, 2]]]])  # (families, cells, seeds, rounds), cumulative
    c = np.array([[[[1, 1, 1], [1, 2, 3], [2, 2, 2]]]])
    wins_b, wins_c = seed_units(b, c)
    assert wins_b.tolist() == [[[1, 1, 1]]] and wins_c.tolist() == [[[0, 1, 1]]]  # the third pair tied
    d = claim_decisions(b, c, ALPHA, "architecture")
    assert d.log_e[0, 0].tolist() == pytest.approx(log_e_value(wins_b[0, 0], wins_c[0, 0], SEED_PRIOR).tolist())
    assert claim_decisions(b, c, ALPHA, "networks").log_e[0, 0, -1] == pytest.approx(log_e_value(5, 6))


# --- the commands ------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def seq_db(db_of):
    return db_of(_grid(_coin, horizons=(1, 50)))


def test_stats_sequential_json(seq_db):
    out = smva("stats", "--db", seq_db, "--sequential", "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    cell = data["sequential"]["50"]
    expected = "decision round rounds rollouts_used rollouts_total e_value p_anytime p_holm path".split()
    assert list(cell) == expected and cell["decision"] == "candidate" and data["sequential"]["1"]["round"] is None
    assert (data["test"], data["alpha"], data["baseline"], data["candidate"]) == ("paired", 0.05, "B0", "M1")
    assert data["claim"] == "networks" and "these trained networks" in data["methods"]["claim"]
    arch = json.loads(smva("stats", "--db", seq_db, "--sequential", "--claim", "architecture", "--json").stdout)
    assert arch["claim"] == "architecture" and "architectures are equal" in arch["methods"]["claim"]
    assert arch["sequential"]["50"]["rounds"] == 2  # two seed pairs: too few to decide
    assert arch["sequential"]["50"]["decision"] == "undecided"
    by_suite = json.loads(smva("stats", "--db", seq_db, "--sequential", "--by-suite", "--json").stdout)
    assert list(by_suite["sequential_by_suite"]["libero_goal"]) == ["1", "50"]


def test_stats_sequential_table(seq_db):
    out = smva("stats", "--db", seq_db, "--sequential", "--alpha", "0.01")
    assert out.returncode == 0, out.stderr
    assert "Anytime-valid sequential test" in out.stdout and "Anytime p after each round" in out.stdout
    assert "at alpha 0.01" in out.stdout and "Claim networks: a decision supports rejecting" in " ".join(
        out.stdout.split()
    )


@pytest.mark.parametrize(
    "args,message",
    [
        (("--alpha", "0"), "--alpha must be between 0 and 1"),
        (("--alpha", "1.5"), "--alpha must be between 0 and 1"),
        (("--test", "sprt"), "--test must be one of paired, step"),
        (("--models", "B0"), "needs two models"),
        (("--format", "csv"), "writes table or json"),
        (("--robustness",), "separate analyses"),
        (("--claim", "seeds"), "--claim must be one of networks, architecture"),
        (("--claim", "architecture", "--test", "step"), "--claim architecture needs test paired"),
    ],
)
def test_stats_sequential_bad_input_is_one_line(seq_db, args, message):
    out = smva("stats", "--db", seq_db, "--sequential", *args)
    assert out.returncode == 2 and out.stdout == ""
    assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr


def test_alpha_without_sequential_is_refused(seq_db):
    out = smva("stats", "--db", seq_db, "--alpha", "0.1")
    assert out.returncode == 2 and "--alpha goes with --sequential" in out.stderr
    out = smva("stats", "--db", seq_db, "--claim", "architecture")
    assert out.returncode == 2 and "--claim goes with --sequential" in out.stderr


def test_power_sequential(seq_db):
    out = smva("power", "--db", seq_db, "--sequential", "--sweeps", "500", "--json")
    assert out.returncode == 0, out.stderr
    sim = json.loads(out.stdout)["sequential"]
    assert sim["sweeps"] == 500 and sim["rollouts_budget"] == 2 * 20 * 2 * 10
    assert sim["cells"] == 2  # the pilot's horizons, as a sweep of them tests them
    assert sim["sweep_rollouts_expected"] >= sim["rollouts_expected"] + sim["rollouts_budget"] * 0.9
    assert 0 <= sim["power"] <= 1 and sim["rollouts_expected"] <= sim["rollouts_budget"]
    table = smva("power", "--rates", "50,65", "--task-sd", "5", "--sequential", "--sweeps", "500")
    assert table.returncode == 0 and "Sequential design" in table.stdout and "fixed McNemar" in table.stdout
    assert "Holm family of 3 cell(s)" in " ".join(table.stdout.split())  # the paper's three horizons
    assert sim["claim"] == "networks" and "Claim networks" in " ".join(table.stdout.split())
    bad = smva("power", "--db", seq_db, "--sequential", "--interaction", "1,50")
    assert bad.returncode == 2 and "not --interaction" in bad.stderr
    for args, message in (
        (("--cells", "2"), "--cells goes with --sequential"),
        (("--sequential", "--cells", "0"), "cells"),
    ):
        bad = smva("power", "--db", seq_db, *args)
        assert bad.returncode == 2 and message in bad.stderr and len(bad.stderr.strip().splitlines()) == 1, bad.stderr
