"""The robustness analysis against hand-computed values, and `smva stats --robustness` / `smva plot --robustness`."""

import json
import shutil

import numpy as np
import pytest
from helpers.cli import smva
from helpers.latex import assert_latex_compiles
from helpers.records import make_records

from smolmamba_cli.analysis.inference import bootstrap_ci
from smolmamba_cli.analysis.robustness import Perturbation, registry_perturbations, robustness, to_json
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import TaskRate, task_rates
from smolmamba_cli.errors import UserError
from smolmamba_cli.results.store import RolloutRecord, Store

# Successes out of 2 trials of each task 0, 1, ... of (model, seed, suite), all at N=1.
WINS = {
    ("X", 0, "B"): [2, 1, 2],
    ("X", 0, "P"): [1, 0, 2, 2],
    ("X", 0, "Q"): [0],
    ("Y", 0, "B"): [2, 2, 2],
    ("Y", 1, "B"): [2, 2, 2],
    ("Y", 0, "P"): [2, 0, 2],
    ("Y", 1, "P"): [2, 2, 2],  # Y's P task 1: 0% and 100% -> 50%
}
PERTURBATIONS = [Perturbation("P", "B", "lan", {0: 0, 1: 1, 2: 2}), Perturbation("Q", "B", "lan", {0: 2})]


def _records():
    return [
        RolloutRecord(model=m, seed=s, suite=su, task_id=t, horizon=1, trial=k, success=k < wins)
        for (m, s, su), by_task in WINS.items()
        for t, wins in enumerate(by_task)
        for k in range(2)
    ]


def test_drops_and_their_difference_match_hand_values():
    rob = robustness(task_rates(_records()), PERTURBATIONS, InferenceSpec(resamples=4000, seed=1), pair=("X", "Y"))
    x, y = rob.drops["P"]["X"][1], rob.drops["P"]["Y"][1]
    # X: perturbed 50, 0, 100 vs base 100, 50, 100 (task 3 maps to nothing and is left out).
    assert (x.rate, x.base_rate, x.drop, x.n_tasks) == pytest.approx((50.0, 250 / 3, 100 / 3, 3))
    # Pair drops 50, 50, 0: a resample of three zeros (1/27 > 2.5%) and of three 50s bound the CI.
    assert (x.ci_low, x.ci_high) == (0.0, 50.0)
    # Y: seeds averaged per task first: perturbed 100, 50, 100 vs base 100 each.
    assert (y.rate, y.base_rate, y.drop) == pytest.approx((250 / 3, 100.0, 50 / 3))
    d = rob.diffs["P"][1]  # Y's drop minus X's per pair: -50, 0, 0
    assert (d.diff, d.ci_low, d.ci_high, d.n_tasks) == (pytest.approx(-50 / 3), -50.0, 0.0, 3)
    # The family pools P's pairs with Q's (Q task 0 vs B task 2: 0 vs 100).
    fam = rob.families["lan"]["X"][1]
    assert (fam.rate, fam.base_rate, fam.drop, fam.n_tasks) == pytest.approx((37.5, 87.5, 50.0, 4))
    assert rob.warnings == ["P: task(s) 3 map to no B task, left out of the paired comparison"]


def test_json_shape():
    out = to_json(
        robustness(task_rates(_records()), PERTURBATIONS, InferenceSpec(resamples=100, seed=0), pair=("X", "Y"))
    )
    p = out["robustness"]["P"]
    assert (p["base"], p["family"]) == ("B", "lan")
    assert set(p["X"]["1"]) == {"rate", "base_rate", "drop", "ci_low", "ci_high", "n_tasks", "n_base_tasks"}
    assert p["drop_difference"]["baseline"] == "X" and p["drop_difference"]["1"]["n_tasks"] == 3
    family = out["robustness_families"]["lan"]
    assert (family["X"]["1"]["n_tasks"], family["X"]["1"]["n_base_tasks"]) == (4, 3)  # B task 2 twice
    assert family["drop_difference"]["1"]["n_base_tasks"] == 3


def test_suite_without_its_base_is_left_out_with_a_warning(tmp_path):
    recs = [r for r in _records() if r.suite != "B"] + [
        RolloutRecord(model="X", seed=0, suite="B2", task_id=0, horizon=1, trial=0, success=True)
    ]
    with pytest.raises(UserError, match=r"no perturbed suite with rollouts of its base suite .*\(suites must include"):
        robustness(task_rates(recs), PERTURBATIONS)  # the library names the selection, `smva stats` its flag:
    db = str(tmp_path / "r.db")
    Store(db).add_records(make_records(models=("X",), suites=("libero_goal_lan",), tasks=(0,), horizons=(1,)))
    r = smva("stats", "--robustness", "--db", db)
    assert r.returncode == 2 and "(--suites must include both, e.g. all,pro:all)" in r.stderr, r.stderr


def test_a_horizon_without_rollouts_is_named():
    rob = robustness(task_rates(_records()), PERTURBATIONS, InferenceSpec(resamples=10, seed=0), asked_horizons=[1, 50])
    assert rob.warnings[0] == "no rollouts at N=50 in the selection, left out: the tables show N=1"


def test_registry_mapping_feeds_the_analysis():
    (mug,) = registry_perturbations(["libero_goal", "libero_object_with_mug", "libero_90"])
    assert (mug.base, mug.family, mug.task_map[1]) == ("libero_object", "with", 3)


def test_stats_and_plot_robustness_end_to_end(tmp_path):
    db = str(tmp_path / "r.db")
    suites = ("libero_goal", "libero_goal_lan", "libero_goal_swap")
    # Perturbed tasks fail for B0 at N=25 only; M1 never fails.
    Store(db).add_records(
        make_records(
            models=("B0", "M1"),
            suites=suites,
            tasks=(0, 1),
            horizons=(1, 25),
            success=lambda m, s, su, t, h, k: not (m == "B0" and su != "libero_goal" and h == 25),
        )
    )
    r = smva("stats", "--robustness", "--json", "--db", db, "--seed", "0")
    assert r.returncode == 0, r.stderr
    rob = json.loads(r.stdout)["robustness"]
    assert list(rob) == ["libero_goal_lan", "libero_goal_swap"]
    lan = rob["libero_goal_lan"]
    assert (lan["base"], lan["family"]) == ("libero_goal", "lan")
    assert lan["B0"]["25"] == {
        "rate": 0.0,
        "base_rate": 100.0,
        "drop": 100.0,
        "ci_low": 100.0,
        "ci_high": 100.0,
        "n_tasks": 2,
        "n_base_tasks": 2,
    }
    assert lan["M1"]["1"]["drop"] == 0.0 and lan["drop_difference"]["25"]["diff"] == -100.0
    r = smva("stats", "--robustness", "--db", db)
    assert r.returncode == 0 and "libero_goal_swap" in r.stdout and "family lan" in r.stdout, r.stderr
    tex = tmp_path / "rob.tex"
    r = smva("stats", "--robustness", "-f", "latex", "-o", str(tex), "--db", db)
    assert r.returncode == 0 and "\\label{tab:robustness}" in tex.read_text()
    if shutil.which("pdflatex"):
        assert_latex_compiles(tmp_path, "rob.tex")
    r = smva("plot", "--robustness", "--out", str(tmp_path / "fig"), "--db", db)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fig" / "robustness_drop.png").stat().st_size > 10_000


def _family_of_perturbations(n_base: int, n_suites: int) -> tuple[list, list[Perturbation]]:
    """`n_suites` perturbed suites of one family, each perturbing all `n_base` tasks of suite B. A base task's
    drop is shared by all its perturbations (its difficulty), plus a small per-suite part; model Y drops
    by half as much as X."""
    rng = np.random.default_rng(0)
    drop = rng.uniform(0, 60, size=n_base)  # the base task's own drop, points
    rates = []
    for t in range(n_base):
        for m in ("X", "Y"):
            rates.append(TaskRate(m, 0, "B", t, 1, 90, 100))
    for k in range(n_suites):
        for t in range(n_base):
            wobble = rng.normal(0, 3)
            rates.append(TaskRate("X", 0, f"P{k}", t, 1, round(90 - drop[t] - wobble), 100))
            rates.append(TaskRate("Y", 0, f"P{k}", t, 1, round(90 - drop[t] / 2 - wobble), 100))
    return rates, [Perturbation(f"P{k}", "B", "f", {t: t for t in range(n_base)}) for k in range(n_suites)]


def test_a_family_row_resamples_base_tasks():
    rates, perturbations = _family_of_perturbations(40, 5)
    rob = robustness(rates, perturbations, InferenceSpec(resamples=4000, seed=2), pair=("X", "Y"))
    fam, diff = rob.families["f"]["X"][1], rob.diffs["family:f"][1]
    assert (fam.n_tasks, fam.n_base_tasks, diff.n_base_tasks) == (200, 40, 40)
    # The 200 pairs as independent: the interval of the old pooled bootstrap.
    pairs = {(a, b): (r_b - r_a) for a, b, r_a, r_b in _pair_drops(rates, perturbations, "X")}
    pooled = bootstrap_ci(np.array(list(pairs.values())), 4000, 0.95, np.random.default_rng(2))
    # Every base task has 5 pairs, so resampling base tasks is the bootstrap of the 40 base-task means.
    by_base = [np.mean([v for (_, b), v in pairs.items() if b == ("B", t)]) for t in range(40)]
    clustered = bootstrap_ci(np.array(by_base), 4000, 0.95, np.random.default_rng(2))
    assert (fam.ci_low, fam.ci_high) == pytest.approx(clustered)
    assert fam.ci_high - fam.ci_low > 1.8 * (pooled[1] - pooled[0])
    # The drop difference too: Y loses half of X's drop, so the interval is about half as wide as X's.
    assert diff.ci_high - diff.ci_low == pytest.approx((fam.ci_high - fam.ci_low) / 2, rel=0.2)
    # A suite row with one pair per base task is the bootstrap over its pairs, draw for draw.
    one = rob.drops["P0"]["X"][1]
    values = np.array([v for (a, _), v in pairs.items() if a[0] == "P0"])
    assert (one.ci_low, one.ci_high) == bootstrap_ci(values, 4000, 0.95, np.random.default_rng(2))


def _pair_drops(rates, perturbations, model):
    rate = {(r.suite, r.task_id): r.rate for r in rates if r.model == model}
    for p in perturbations:
        for t, b in p.task_map.items():
            yield (p.suite, t), (p.base, b), rate[(p.suite, t)], rate[(p.base, b)]
