"""analysis.power checked by simulation: data drawn with known variance components, then the estimates,
the predicted spread of the paired estimate, its CI coverage and the power against what happens."""

from __future__ import annotations

import math

import numpy as np
import pytest

from smolmamba_cli.analysis.power import assumed, components, half_width, needed, power, variance
from smolmamba_cli.analysis.stats import TaskRate
from smolmamba_cli.errors import UserError

TRUE = {"task_sd": 10.0, "diff_sd": 6.0, "seed_sd": 3.0, "seed_task_sd": 4.0}  # points


def draw_p(rng, studies, tasks, seeds, *, mean=50.0, effect=0.0, task_sd, diff_sd, seed_sd, seed_task_sd):
    """(model -> (studies, tasks, seeds)) true success probabilities of the model of analysis.power."""
    common = rng.normal(mean, task_sd, (studies, tasks, 1))
    delta = rng.normal(effect, diff_sd, (studies, tasks, 1))  # candidate - baseline, per task
    out = {}
    for model, sign in (("B0", -0.5), ("M1", 0.5)):
        u = rng.normal(0, seed_sd, (studies, 1, seeds))
        v = rng.normal(0, seed_task_sd, (studies, tasks, seeds))
        out[model] = np.clip(common + sign * delta + u + v, 0, 100) / 100
    return out


def pilot_rates(rng, tasks, seeds, trials, **kwargs) -> tuple[list[TaskRate], float]:
    """One simulated pilot at one horizon as TaskRates, and its true mean p(1 - p) in points^2."""
    p = draw_p(rng, 1, tasks, seeds, **kwargs)
    rates = [
        TaskRate(model, s, "libero_goal", t, 50, int(rng.binomial(trials, p[model][0, t, s])), trials)
        for model in p
        for t in range(tasks)
        for s in range(seeds)
    ]
    return rates, float(np.mean([1e4 * q * (1 - q) for q in p.values()]))


def test_components_recover_known_values():
    rng = np.random.default_rng(0)
    estimates, within = [], []
    for _ in range(30):
        rates, w = pilot_rates(rng, 100, 10, 20, **TRUE)
        estimates.append(components(rates, "B0", "M1", {50: 1.0}))
        within.append(w)

    def mean(name: str, model: str | None = None) -> float:
        return float(np.mean([getattr(c, name) if model is None else getattr(c, name)[model] for c in estimates]))

    assert mean("between_tasks") == pytest.approx(TRUE["diff_sd"] ** 2, rel=0.15)
    for model in ("B0", "M1"):
        assert mean("seed", model) == pytest.approx(TRUE["seed_sd"] ** 2, rel=0.3)
        assert mean("seed_task", model) == pytest.approx(TRUE["seed_task_sd"] ** 2, rel=0.15)
        assert mean("within", model) == pytest.approx(np.mean(within), rel=0.02)
    c = estimates[0]
    assert (c.tasks, c.seeds, c.trials) == (100, 10, 20) and c.notes == []


def _truth(within: float, **design):
    from smolmamba_cli.analysis.power import Components

    models = ("B0", "M1")
    return Components(
        TRUE["diff_sd"] ** 2,
        {m: TRUE["seed_sd"] ** 2 for m in models},
        {m: TRUE["seed_task_sd"] ** 2 for m in models},
        {m: within for m in models},
        0.0,
        design["tasks"],
        design["seeds"],
        design["trials"],
    )


def test_predicted_spread_coverage_and_power_match_simulation():
    rng = np.random.default_rng(1)
    studies, tasks, seeds, trials, effect = 4000, 40, 3, 10, 5.0
    p = draw_p(rng, studies, tasks, seeds, effect=effect, **TRUE)
    rate = {m: 100 * rng.binomial(trials, q) / trials for m, q in p.items()}
    estimate = (rate["M1"].mean(axis=2) - rate["B0"].mean(axis=2)).mean(axis=1)  # (studies,)
    within = float(np.mean([1e4 * q * (1 - q) for q in p.values()]))
    truth = _truth(within, tasks=tasks, seeds=seeds, trials=trials)

    se = math.sqrt(variance(truth, tasks, seeds, trials))
    assert estimate.std() == pytest.approx(se, rel=0.05)  # the sd of 4,000 draws is within ~1.1%
    hw = half_width(truth, tasks, seeds, trials)
    assert np.mean(np.abs(estimate - effect) <= hw) == pytest.approx(0.95, abs=0.015)
    assert np.mean(np.abs(estimate) > hw) == pytest.approx(power(truth, effect, tasks, seeds, trials), abs=0.03)
    # Without the seed terms: the spread for fixed trained networks, smaller.
    assert variance(truth, tasks, seeds, trials, "tasks") == pytest.approx(se**2 - 2 * TRUE["seed_sd"] ** 2 / seeds)


def test_a_pilots_components_predict_the_half_width():
    rng = np.random.default_rng(2)
    rates, within = pilot_rates(rng, 200, 8, 20, **TRUE)
    est = components(rates, "B0", "M1", {50: 1.0})
    truth = _truth(within, tasks=200, seeds=8, trials=20)
    for design in ((40, 3, 10), (40, 5, 50), (200, 3, 10)):
        assert half_width(est, *design) == pytest.approx(half_width(truth, *design), rel=0.2)


def test_interaction_components_add_both_horizons_binomial_parts():
    rng = np.random.default_rng(3)
    rates, _ = pilot_rates(rng, 60, 4, 10, **TRUE)
    at_1 = [TaskRate(r.model, r.seed, r.suite, r.task_id, 1, min(r.trials, r.successes + 3), r.trials) for r in rates]
    one = components(rates, "B0", "M1", {50: 1.0})
    both = components(rates + at_1, "B0", "M1", {1: 1.0, 50: -1.0})
    from smolmamba_cli.analysis.power import _unbiased_bernoulli

    for model in ("B0", "M1"):
        expected = np.mean([_unbiased_bernoulli(r.successes, r.trials) for r in rates + at_1 if r.model == model]) * 2
        assert both.within[model] == pytest.approx(expected)
        assert both.within[model] > one.within[model]


def test_needed_is_the_smallest_design_reaching_the_target():
    truth = _truth(2400.0, tasks=40, seeds=3, trials=10)
    design = {"tasks": 40, "seeds": 3, "trials": 10}
    target = 0.8 * half_width(truth, **design)
    for n in needed(truth, target, **design):
        if n.value is None:
            grown = {**design, n.factor: 10**7}
            assert half_width(truth, **grown) > target and n.floor > target
            continue
        assert half_width(truth, **{**design, n.factor: n.value}) <= target
        assert n.value == 1 or half_width(truth, **{**design, n.factor: n.value - 1}) > target
    by = {n.factor: n for n in needed(truth, target, **design)}
    # Trials alone cannot beat the between-task and seed terms here; seeds and tasks can.
    assert by["trials"].value is None and by["seeds"].value is not None and by["tasks"].value is not None


def test_given_rates_alone_give_the_binomial_half_width():
    # The protocol note: 1,200 episodes per model and horizon give about +-4 points on the difference.
    c = assumed([54.0, 62.0], [1.0], task_sd=0, seed_sd=0, baseline="B0", candidate="M1", design=(40, 3, 10))
    assert c.estimate == pytest.approx(8.0) and c.notes
    expected = 1.959964 * math.sqrt((54 * 46 + 62 * 38) / 1200)
    assert half_width(c, 40, 3, 10) == pytest.approx(expected, rel=1e-5)
    inter = assumed(
        [76.0, 54.0, 76.0, 62.0], [1.0, -1.0], task_sd=2, seed_sd=1, baseline="B0", candidate="M1", design=(40, 3, 10)
    )
    assert inter.estimate == pytest.approx(-8.0)
    assert inter.within["B0"] == pytest.approx(76 * 24 + 54 * 46)
    with pytest.raises(UserError, match="rates needs 4"):
        assumed([50.0, 60.0], [1.0, -1.0], task_sd=0, seed_sd=0, baseline="B0", candidate="M1", design=(1, 1, 1))
    with pytest.raises(UserError, match="target must be > 0 points"):
        needed(c, 0, 40, 3, 10)


def test_one_seed_pilot_is_noted():
    rng = np.random.default_rng(4)
    rates, _ = pilot_rates(rng, 30, 1, 10, **TRUE)
    c = components(rates, "B0", "M1", {50: 1.0})
    assert c.seed == {"B0": 0.0, "M1": 0.0} and any("one seed" in n for n in c.notes)
    with pytest.raises(UserError, match="no task in common"):
        components(rates, "B0", "M1", {25: 1.0})


# --- the command ---------------------------------------------------------------------------------


def _pilot(rng) -> list:
    from smolmamba_cli.results.store import RolloutRecord

    p = draw_p(rng, 1, 12, 3, effect=5.0, **TRUE)
    return [
        RolloutRecord(model, s, "libero_goal", t, h, k, bool(rng.random() < p[model][0, t, s] - 0.2 * (h == 50)))
        for model in p
        for t in range(12)
        for s in range(3)
        for h in (1, 50)
        for k in range(10)
    ]


def test_cli_power_from_a_pilot(db_of):
    import json

    from typer.testing import CliRunner

    from smolmamba_cli.analysis.stats import task_rates
    from smolmamba_cli.cli import app
    from smolmamba_cli.results.store import Store

    db = db_of(_pilot(np.random.default_rng(5)))
    args = ["power", "--db", db, "--seeds", "3,6", "--trials", "10,40", "--target", "5", "--effect", "8"]
    result = CliRunner().invoke(app, [*args, "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    est = components(task_rates(Store(db, read_only=True).records()), "B0", "M1", {50: 1.0})
    assert out["contrast"] == "M1−B0 at N=50" and out["components"]["between_tasks"] == pytest.approx(est.between_tasks)
    assert [(d["seeds"], d["trials"]) for d in out["designs"]] == [(3, 10), (3, 40), (6, 10), (6, 40)]
    assert out["designs"][0]["half_width"] == pytest.approx(half_width(est, 12, 3, 10))
    assert out["designs"][3]["power"] == pytest.approx(power(est, 8.0, 12, 6, 40))
    assert set(out["needed"]) == {"trials", "seeds", "tasks"} and out["needed_with"] == {
        "tasks": 12,
        "seeds": 3,
        "trials": 10,
    }
    text = CliRunner().invoke(app, [*args, "--interaction", "1,50"]).stdout
    assert "Variance components of M1−B0 drop N=1→50" in text and "Needed for a CI half-width of ±5.0" in text


def test_cli_power_from_given_rates():
    import json

    from typer.testing import CliRunner

    from smolmamba_cli.cli import app

    result = CliRunner().invoke(app, ["power", "--rates", "54,62", "--json"])
    assert result.exit_code == 0, result.output
    out = json.loads(result.stdout)
    first = out["designs"][0]
    assert (first["tasks"], first["seeds"], first["trials"], first["rollouts"]) == (40, 3, 10, 1200)
    assert first["half_width"] == pytest.approx(1.959964 * math.sqrt((54 * 46 + 62 * 38) / 1200), rel=1e-5)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--rates", "50,60,70"], "--rates needs 2 percentages"),
        (["--task-sd", "3"], "go with --rates"),
        (["--rates", "50,60", "--interaction", "50,1"], "A < B"),
        (["--rates", "50,60", "--bootstrap", "trials"], "--bootstrap must be one of"),
    ],
)
def test_cli_power_bad_input(args, message):
    from typer.testing import CliRunner

    from smolmamba_cli.cli import app

    with pytest.raises(UserError, match=message):
        CliRunner().invoke(app, ["power", *args], catch_exceptions=False)


def test_the_notes_of_smva_power_are_sentences(tmp_path):
    import shutil
    from pathlib import Path

    from smolmamba_cli.analysis.power import analyse
    from smolmamba_cli.analysis.selection import select_records
    from smolmamba_cli.analysis.stats import task_rates
    from smolmamba_cli.report.power import power_tables

    # The example pilot: both models vary less between seeds than their trials would, two notes in a row.
    db = tmp_path / "example.db"
    shutil.copy(Path(__file__).resolve().parent.parent / "results.db.example", db)
    pilot = analyse(task_rates(select_records(db)[0]), baseline="B0", candidate="M1")
    given = analyse(None, baseline="B0", candidate="M1", given=[54.0, 62.0])
    for p in (pilot, given):
        notes = [n for table in power_tables(p) for n in table.notes]
        assert notes and all(n[0].isupper() and n.endswith(".") for n in notes), notes
    caption = power_tables(pilot)[0].caption
    assert "so the plan errs on the safe side. M1's rates vary less" in caption
