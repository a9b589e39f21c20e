"""analysis.compute and `smva stats --compute` / `smva plot --frontier`: the cost of success per model and N."""

import dataclasses
import json
import types

import pytest
from helpers.png import png_size
from helpers.records import make_records
from matplotlib.backends.backend_agg import FigureCanvasAgg
from typer.testing import CliRunner

from smolmamba_cli.analysis.compute import (
    CONTROL_DT,
    UNRECORDED,
    compute_cells,
    layout_label,
    min_delay_steps,
    pareto,
    realtime,
)
from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError
from smolmamba_cli.report.compute import FRONTIER_FILE, frontier_figure, frontier_points

GFLOP = 10**9


def test_min_delay_steps_and_realtime_edges():
    assert CONTROL_DT == 1 / 20
    assert min_delay_steps(0.0) == 0
    assert min_delay_steps(1.0) == 1
    assert min_delay_steps(50.0) == 1  # exactly one control period
    assert min_delay_steps(50.001) == 2
    assert min_delay_steps(100.0) == 2
    assert min_delay_steps(120.0, dt=0.1) == 2
    with pytest.raises(ValueError):
        min_delay_steps(-1.0)
    assert realtime(5, 5, 50) and realtime(0, 1, 50) and not realtime(6, 5, 50)
    # The actions d..d+N-1 must exist: at N = chunk size no delay fits.
    assert realtime(2, 48, chunk_size=50) and not realtime(3, 48, chunk_size=50) and not realtime(1, 50, chunk_size=50)
    assert realtime(0, 50, chunk_size=50)
    # Without a chunk size it is unknown, never "yes": the review's M1 at N=50 with min d 18.
    assert realtime(18, 50, None) is None and realtime(0, 1, None) is None


LAYOUT = dict(engine="in-process", torch_threads=1)


def _measured(records, model_cost: dict):
    """Records with the compute columns: per model (flops per call, warm call latency ms); each rollout's calls
    take that latency plus its trial (ms), policy seconds = calls x latency."""
    out = []
    for r in records:
        flops, ms = model_cost[r.model]
        calls = -(-100 // r.horizon)  # a 100-step episode
        out.append(
            dataclasses.replace(
                r,
                steps=100,
                policy_calls=calls,
                flops_per_call=flops,
                call_ms=[ms + r.trial] * calls,
                policy_seconds=calls * ms / 1000,
                policy_batch=1.0,
                **LAYOUT,
            )
        )
    return out


COST = {"B0": (600 * GFLOP, 110.0), "M1": (560 * GFLOP, 90.0)}
CHUNKS = {"B0": 50, "M1": 50}


def _records():
    # B0 succeeds in every trial at N=1 only; M1 at both; trials 0 and 1 of 2 tasks.
    base = make_records(models=("B0", "M1"), horizons=(1, 10), success=lambda m, s, su, t, h, k: m == "M1" or h == 1)
    return _measured(base, COST)


def test_cells():
    c = compute_cells(_records(), chunk_sizes=CHUNKS)
    assert c.models == ["B0", "M1"] and c.warnings == []
    b0 = c.cells["B0"]
    assert sorted(b0) == [1, 10] and b0[1].rate == 100.0 and b0[10].rate == 0.0 and b0[1].n == 4
    assert b0[1].calls_per_episode == 100 and b0[10].calls_per_episode == 10
    assert b0[1].gflops_per_call == pytest.approx(600)
    assert b0[10].gflops_per_episode == pytest.approx(6000)
    assert b0[10].gflops_per_step == pytest.approx(60) and b0[1].gflops_per_step == pytest.approx(600)
    assert b0[10].policy_s_per_episode == pytest.approx(1.1)
    (lat,) = b0[10].latency.values()
    assert list(b0[10].latency) == ["in-process, 1 thread"] and (lat.rollouts, lat.calls) == (4, 40)
    assert lat.p50_ms == pytest.approx(110.5) and lat.p90_ms == pytest.approx(111) and lat.p99_ms == 111
    # 111 ms at 50 ms a step: 3 steps; real-time at N=10, not at N=1.
    assert lat.min_delay_steps == 3 and lat.realtime and not b0[1].latency["in-process, 1 thread"].realtime
    assert c.cells["M1"][1].latency["in-process, 1 thread"].min_delay_steps == 2  # 91 ms


def test_the_delay_is_taken_at_the_p90_of_every_call_not_at_a_median_of_medians():
    """One call in five at 400 ms, the rest at 40: each rollout's median (and the median of those) is 40 ms, one
    control step, real time at N=1 by that rule; but a fifth of the chunks would be 8 steps late."""
    rows = [
        dataclasses.replace(r, call_ms=[40.0, 40.0, 400.0, 40.0, 40.0] * 4, latency_ms_p50=40.0, latency_ms_p90=256.0)
        for r in _records()
    ]
    lat = compute_cells(rows, chunk_sizes=CHUNKS).cells["B0"][1].latency["in-process, 1 thread"]
    assert lat.p50_ms == 40 and lat.p90_ms == pytest.approx(400) and lat.min_delay_steps == 8
    assert lat.realtime is False


def test_the_delay_is_counted_in_each_benchmarks_control_steps():
    """A 30 ms call is one of LIBERO's 50 ms steps but three of Meta-World's 12.5 ms ones; a robot's rollouts
    (their fps is in their protocol) and a cell mixing two periods have none: unknown, never 'yes'."""

    def cell(suites):
        rows = [
            dataclasses.replace(r, call_ms=[30.0] * r.policy_calls)
            for r in _measured(make_records(suites=suites, horizons=(10,)), COST)
        ]
        return compute_cells(rows, chunk_sizes={"B0": 50}).cells["B0"][10].latency["in-process, 1 thread"]

    libero, metaworld = cell(("libero_goal",)), cell(("metaworld_easy",))
    assert (libero.control_dt_s, libero.min_delay_steps, libero.realtime) == (0.05, 1, True)
    assert (metaworld.control_dt_s, metaworld.min_delay_steps, metaworld.realtime) == (1 / 80, 3, True)
    for suites in (("robot:pick-up-the-cube",), ("libero_goal", "metaworld_easy")):
        unknown = cell(suites)
        assert (unknown.control_dt_s, unknown.min_delay_steps, unknown.realtime) == (None, None, None)


def test_the_control_periods_are_the_envs_own():
    """LIBERO's simulator steps at 20 Hz; lerobot's MetaworldEnv declares 80 (its render_fps)."""
    from smolmamba_cli import benchmarks
    from smolmamba_cli.metaworld import env as metaworld_env

    assert benchmarks.control_dt("libero_10") == 1 / 20
    assert benchmarks.control_dt("metaworld_mt50") == 1 / metaworld_env.fps()


def test_latencies_are_split_by_layout_never_pooled():
    """The review's case: one grid, one protocol, B0 at N=1 through three layouts."""
    rows = []
    for r, (engine, threads, ms) in zip(
        _records(), [("in-process", 2, 575.0), ("policy-server", 1, 171.0), ("ray", 1, 64.0)] * 100
    ):
        rows.append(dataclasses.replace(r, engine=engine, torch_threads=threads, call_ms=[ms] * r.policy_calls))
    cell = compute_cells(rows, chunk_sizes=CHUNKS).cells["B0"][1]
    assert {k: v.min_delay_steps for k, v in cell.latency.items()} == {
        "in-process, 2 threads": 12,
        "policy-server, 1 thread": 4,
        "ray, 1 thread": 2,
    }
    assert cell.n == 4 and sum(v.rollouts for v in cell.latency.values()) == 4  # outcomes pool, latencies do not
    assert layout_label(dataclasses.replace(rows[0], engine=None)) == UNRECORDED


def test_cold_first_calls_are_apart_from_the_warm_ones():
    rows = [dataclasses.replace(r, cold_ms=379.0 + r.trial if r.trial == 0 else None) for r in _records()]
    lat = compute_cells(rows, chunk_sizes=CHUNKS).cells["B0"][10].latency["in-process, 1 thread"]
    assert lat.cold_ms == 379.0 and lat.p99_ms == 111  # the cold call is in no quantile


def test_missing_measurements_are_null_and_counted():
    records = _records()
    old = [
        dataclasses.replace(r, flops_per_call=None, call_ms=None, engine=None, torch_threads=None)
        for r in records
        if r.model == "B0"
    ]
    c = compute_cells(old + [r for r in records if r.model == "M1"], chunk_sizes=CHUNKS)
    cell = c.cells["B0"][10]
    assert cell.gflops_per_call is None and cell.gflops_per_episode is None and cell.gflops_per_step is None
    (lat,) = cell.latency.values()
    assert list(cell.latency) == [UNRECORDED] and lat.p90_ms is None
    assert lat.min_delay_steps is None and lat.realtime is None
    assert cell.policy_s_per_episode == pytest.approx(1.1)  # what the rows have is still used
    assert c.cells["M1"][10].gflops_per_call == pytest.approx(560)
    assert len(c.warnings) == 1 and c.warnings[0].startswith("8 of 16 rollouts lack compute measurements")


def test_per_episode_cost_rewards_success_and_per_step_does_not():
    """The review's case: equal FLOPs per call, 80% against 20% success at N=50 on 280-step episodes. A success
    stops early, so per episode the better model reads cheaper; per step they cost the same."""
    rows = []
    for r in make_records(models=("A", "B"), horizons=(50,), trials=tuple(range(10)), tasks=(0,), seeds=(0,)):
        ok = r.trial < (8 if r.model == "A" else 2)
        steps = 100 if ok else 280
        rows.append(
            dataclasses.replace(
                r,
                success=ok,
                steps=steps,
                policy_calls=-(-steps // 50),
                flops_per_call=559 * GFLOP,
                **LAYOUT,
                call_ms=[75.0],
            )
        )
    a, b = (compute_cells(rows).cells[m][50] for m in "AB")
    assert a.gflops_per_episode < b.gflops_per_episode
    assert a.gflops_per_step == pytest.approx(b.gflops_per_step, rel=0.1) != a.gflops_per_episode


def test_the_frontier_is_drawn_per_control_step():
    """A costs twice B per call and succeeds more. Per episode its successes make it cheaper and the front
    drops B; per control step B is the cheaper one, and both are on the front."""
    rows = []
    for r in make_records(models=("A", "B"), horizons=(10,), trials=tuple(range(10)), tasks=(0,), seeds=(0,)):
        ok = r.trial < (9 if r.model == "A" else 5)
        steps = 40 if ok else 280
        flops = (2 if r.model == "A" else 1) * 100 * GFLOP
        rows.append(
            dataclasses.replace(r, success=ok, steps=steps, policy_calls=steps // 10, flops_per_call=flops, **LAYOUT)
        )
    c = compute_cells(rows)
    assert c.cells["A"][10].gflops_per_episode < c.cells["B"][10].gflops_per_episode  # per episode: A dominates
    assert {m: pts[0][3] for m, pts in frontier_points(c).items()} == {"A": True, "B": True}


def test_pareto():
    assert pareto([]) == []
    assert pareto([(1.0, 0.5)]) == [True]
    # (2, 0.5) is dominated by (1, 0.5): as good for less; (3, 0.9) costs most but succeeds most.
    assert pareto([(1.0, 0.5), (2.0, 0.5), (3.0, 0.9), (2.5, 0.8), (2.6, 0.7)]) == [True, False, True, True, False]
    assert pareto([(1.0, 0.5), (1.0, 0.5)]) == [True, True]  # equal points dominate neither


def test_frontier_figure():
    c = compute_cells(_records())
    points = frontier_points(c)
    # M1 at N=10 (56 GFLOPs a step, 100%) dominates everything but nothing beats it: the only optimal point.
    assert {(m, h): on for m, pts in points.items() for h, _cost, _rate, on in pts} == {
        ("B0", 1): False,
        ("B0", 10): False,
        ("M1", 1): False,
        ("M1", 10): True,
    }
    fig = frontier_figure(c)
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
    assert ax.get_xlabel() == "GFLOPs per control step (log)"
    assert ax.get_xscale() == "log" and [t.get_text() for t in ax.get_legend().get_texts()] == [
        "B0",
        "M1",
        "Pareto-optimal",
    ]
    assert [len(line.get_xdata()) for line in ax.get_lines()] == [2, 2]
    assert len(ax.collections[0].get_offsets()) == 1  # one ring
    with pytest.raises(UserError, match="no rollouts with a FLOP count"):
        frontier_figure(compute_cells(make_records()))


def test_rate_is_stats_rate_and_errors_are_no_outcomes():
    """The rate is smva stats': each seed's mean task rate, averaged over seeds, in %; a crashed rollout is no
    outcome (not a failure, and not in n or the per-episode means)."""
    rows = make_records(models=("B0",), seeds=(0, 1), tasks=(0,), horizons=(1,), trials=(0, 1, 2, 3))
    # seed 0: 4 of 4; seed 1: only trial 0 ran (a success), trials 1-3 crashed.
    rows = [
        dataclasses.replace(r, error="boom", success=False, policy_calls=0) if r.seed == 1 and r.trial else r
        for r in _measured(rows, COST)
    ]
    cell = compute_cells(rows).cells["B0"][1]
    assert cell.rate == 100.0 and cell.n == 5 and cell.calls_per_episode == 100.0
    assert compute_cells(rows, chunk_sizes=CHUNKS).warnings == []
    half = [dataclasses.replace(r, success=r.trial < 2) if r.seed == 0 else r for r in rows]
    # seed 0: 50%, seed 1: 100% -> 75 (pooled over rollouts it would be 3 of 5 = 60)
    assert compute_cells(half).cells["B0"][1].rate == 75.0


def test_realtime_uses_each_models_chunk_size_and_is_unknown_without_one():
    c = compute_cells(_records(), chunk_sizes={"B0": 10})
    lat = c.cells["B0"][10].latency["in-process, 1 thread"]
    assert lat.min_delay_steps == 3 and lat.realtime is False  # 3 + 10 > 10
    assert c.cells["M1"][10].latency["in-process, 1 thread"].realtime is None  # no chunk size recorded for M1
    assert c.warnings == [
        "no chunk size recorded for M1: real-time is unknown there (a sweep stores it with the run from the checkpoint)"
    ]


def test_run_chunk_sizes():
    from smolmamba_cli.analysis.compute import run_chunk_sizes

    def run(label, size, stored=None):
        config = None if size is None else {"policy": {"chunk_size": size}}
        return types.SimpleNamespace(label=label, config=config, chunk_size=stored)

    runs = [run("B0", 50), run("B0", 50), run("M1", None), run("X", 50), run("X", 40), run("S", None, 50)]
    assert run_chunk_sizes(runs) == {"B0": 50, "S": 50}  # S: a sweep's run, stored from its checkpoint


def test_cli_compute_json_latex_and_frontier(db_of, tmp_path):
    db = db_of(_records())
    runner = CliRunner()
    res = runner.invoke(app, ["stats", "--compute", "--json", "--db", db])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    cell = out["compute"]["B0"]["10"]
    assert cell == {
        "rate": 0.0,
        "n": 4,
        "calls_per_episode": 10.0,
        "gflops_per_call": pytest.approx(600),
        "gflops_per_step": pytest.approx(60),
        "gflops_per_episode": pytest.approx(6000),
        "policy_s_per_episode": pytest.approx(1.1),
        "latency": {
            "in-process, 1 thread": {
                "rollouts": 4,
                "calls": 40,
                "rows_per_call": 1.0,
                "cold_ms": None,
                "p50_ms": 110.5,
                "p90_ms": 111.0,
                "p99_ms": 111.0,
                "control_dt_s": 0.05,
                "min_delay_steps": 3,
                "realtime": None,  # db_of's runs record no chunk size
            }
        },
    }
    assert out["delay_quantile"] == 90 and any("no chunk size recorded" in w for w in out["warnings"])
    res = runner.invoke(app, ["stats", "--compute", "--format", "latex", "--db", db])
    assert res.exit_code == 0 and "\\toprule" in res.stdout and "stats --compute" in res.stdout
    res = runner.invoke(app, ["stats", "--compute", "--db", db])
    assert res.exit_code == 0 and "real-time" in res.stdout and "GFLOPs/step" in res.stdout
    assert "unknown" in res.stdout and "yes" not in res.stdout
    for bad, message in (
        (["--format", "csv"], "--compute writes table, json, latex, not csv"),
        (["--paired"], "--compute has no --paired"),
        (["--by-delay"], "--compute is an analysis of its own"),
    ):
        res = runner.invoke(app, ["stats", "--compute", "--db", db, *bad])
        assert res.exit_code != 0 and message in str(res.exception), bad
    res = runner.invoke(app, ["plot", "--frontier", "--db", db, "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    assert png_size(tmp_path / FRONTIER_FILE)[0] > 400


def test_cli_compute_warns_on_rows_without_measurements(db_of):
    res = CliRunner().invoke(app, ["stats", "--compute", "--json", "--db", db_of(make_records())])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    cell = out["compute"]["B0"]["1"]
    assert cell["gflops_per_call"] is None and cell["latency"][UNRECORDED]["realtime"] is None
    assert "4 of 4 rollouts lack compute measurements" in res.stderr


def test_report_page_shows_the_compute_section_and_frontier(db_of, tmp_path):
    from smolmamba_cli.analysis.spec import InferenceSpec
    from smolmamba_cli.report import page

    opts = page.ReportOptions(db=db_of(_records()), spec=InferenceSpec(resamples=50))
    report = page.build(opts, tmp_path / "r")
    (section,) = [s for s in report.sections if s.heading == "Compute and real-time feasibility"]
    assert section.tables[0].name == "compute" and section.command.startswith("smva stats --compute --db ")
    assert [f.file for f in section.figures] == [FRONTIER_FILE] and png_size(tmp_path / "r" / FRONTIER_FILE)
    # Rollouts without measurements (every database before them): no section, no figure.
    old = page.build(page.ReportOptions(db=db_of(make_records()), spec=InferenceSpec(resamples=50)), tmp_path / "o")
    assert not [s for s in old.sections if s.heading.startswith("Compute")]
    assert not (tmp_path / "o" / FRONTIER_FILE).exists()
