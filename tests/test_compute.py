"""analysis.compute and `smva stats --compute` / `smva plot --frontier`: the cost of success per model and N."""

import dataclasses
import json
import types

import pytest
from helpers.png import png_size
from helpers.records import make_records
from matplotlib.backends.backend_agg import FigureCanvasAgg
from typer.testing import CliRunner

from smolmamba_cli.analysis.compute import CONTROL_DT, compute_cells, min_delay_steps, pareto, realtime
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
    assert realtime(5, 5) and realtime(0, 1) and not realtime(6, 5)
    # The actions d..d+N-1 must exist: at N = chunk size no delay fits.
    assert realtime(2, 48, chunk_size=50) and not realtime(3, 48, chunk_size=50) and not realtime(1, 50, chunk_size=50)
    assert realtime(0, 50, chunk_size=50)


def _measured(records, model_cost: dict):
    """Records with the compute columns: per model (flops per call, latency p50 ms); policy seconds = calls x p50."""
    out = []
    for r in records:
        flops, p50 = model_cost[r.model]
        calls = -(-100 // r.horizon)  # a 100-step episode
        out.append(
            dataclasses.replace(
                r,
                steps=100,
                policy_calls=calls,
                flops_per_call=flops,
                latency_ms_p50=p50 + r.trial,  # rollouts' medians 0 and 1 ms apart: the cell takes their median
                latency_ms_p90=2 * p50,
                policy_seconds=calls * p50 / 1000,
            )
        )
    return out


COST = {"B0": (600 * GFLOP, 110.0), "M1": (560 * GFLOP, 90.0)}


def _records():
    # B0 succeeds in every trial at N=1 only; M1 at both; trials 0 and 1 of 2 tasks.
    base = make_records(models=("B0", "M1"), horizons=(1, 10), success=lambda m, s, su, t, h, k: m == "M1" or h == 1)
    return _measured(base, COST)


def test_cells():
    c = compute_cells(_records())
    assert c.models == ["B0", "M1"] and c.warnings == []
    b0 = c.cells["B0"]
    assert sorted(b0) == [1, 10] and b0[1].rate == 100.0 and b0[10].rate == 0.0 and b0[1].n == 4
    assert b0[1].calls_per_episode == 100 and b0[10].calls_per_episode == 10
    assert b0[1].gflops_per_call == pytest.approx(600)
    assert b0[10].gflops_per_episode == pytest.approx(6000)
    assert b0[10].policy_s_per_episode == pytest.approx(1.1)
    assert b0[10].latency_ms_p50 == pytest.approx(110.5)  # median of 110 and 111
    assert b0[10].latency_ms_p90 == pytest.approx(220)
    # 110.5 ms at 50 ms a step: 3 steps; real-time at N=10, not at N=1.
    assert b0[10].min_delay_steps == 3 and b0[10].realtime and not b0[1].realtime
    assert c.cells["M1"][1].min_delay_steps == 2  # 90.5 ms


def test_missing_measurements_are_null_and_counted():
    records = _records()
    old = [dataclasses.replace(r, flops_per_call=None, latency_ms_p50=None) for r in records if r.model == "B0"]
    c = compute_cells(old + [r for r in records if r.model == "M1"])
    cell = c.cells["B0"][10]
    assert cell.gflops_per_call is None and cell.gflops_per_episode is None and cell.latency_ms_p50 is None
    assert cell.min_delay_steps is None and cell.realtime is None
    assert cell.policy_s_per_episode == pytest.approx(1.1)  # what the rows have is still used
    assert c.cells["M1"][10].gflops_per_call == pytest.approx(560)
    assert len(c.warnings) == 1 and c.warnings[0].startswith("8 of 16 rollouts lack compute measurements")


def test_pareto():
    assert pareto([]) == []
    assert pareto([(1.0, 0.5)]) == [True]
    # (2, 0.5) is dominated by (1, 0.5): as good for less; (3, 0.9) costs most but succeeds most.
    assert pareto([(1.0, 0.5), (2.0, 0.5), (3.0, 0.9), (2.5, 0.8), (2.6, 0.7)]) == [True, False, True, True, False]
    assert pareto([(1.0, 0.5), (1.0, 0.5)]) == [True, True]  # equal points dominate neither


def test_frontier_figure():
    c = compute_cells(_records())
    points = frontier_points(c)
    # M1 at N=10 (5,600 GFLOPs, 100%) dominates everything but nothing beats it: the only optimal point.
    assert {(m, h): on for m, pts in points.items() for h, _cost, _rate, on in pts} == {
        ("B0", 1): False,
        ("B0", 10): False,
        ("M1", 1): False,
        ("M1", 10): True,
    }
    fig = frontier_figure(c)
    FigureCanvasAgg(fig).draw()
    ax = fig.axes[0]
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
    assert compute_cells(rows).warnings == []
    half = [dataclasses.replace(r, success=r.trial < 2) if r.seed == 0 else r for r in rows]
    # seed 0: 50%, seed 1: 100% -> 75 (pooled over rollouts it would be 3 of 5 = 60)
    assert compute_cells(half).cells["B0"][1].rate == 75.0


def test_realtime_uses_each_models_chunk_size():
    c = compute_cells(_records(), chunk_sizes={"B0": 10})
    assert c.cells["B0"][10].min_delay_steps == 3 and c.cells["B0"][10].realtime is False  # 3 + 10 > 10
    assert compute_cells(_records()).cells["B0"][10].realtime is True  # N alone: 3 <= 10
    assert c.cells["M1"][10].realtime is True  # no chunk size recorded for M1


def test_run_chunk_sizes():
    from smolmamba_cli.analysis.compute import run_chunk_sizes

    def run(label, size):
        return types.SimpleNamespace(label=label, config=None if size is None else {"policy": {"chunk_size": size}})

    assert run_chunk_sizes([run("B0", 50), run("B0", 50), run("M1", None), run("X", 50), run("X", 40)]) == {"B0": 50}


def test_cli_compute_json_latex_and_frontier(db_of, tmp_path):
    db = db_of(_records())
    runner = CliRunner()
    res = runner.invoke(app, ["stats", "--compute", "--json", "--db", db])
    assert res.exit_code == 0, res.output
    cell = json.loads(res.stdout)["compute"]["B0"]["10"]
    assert cell == {
        "rate": 0.0,
        "calls_per_episode": 10.0,
        "gflops_per_call": pytest.approx(600),
        "gflops_per_episode": pytest.approx(6000),
        "policy_s_per_episode": pytest.approx(1.1),
        "latency_ms_p50": 110.5,
        "latency_ms_p90": 220.0,
        "min_delay_steps": 3,
        "realtime": True,
        "n": 4,
    }
    res = runner.invoke(app, ["stats", "--compute", "--format", "latex", "--db", db])
    assert res.exit_code == 0 and "\\toprule" in res.stdout and "stats --compute" in res.stdout
    res = runner.invoke(app, ["stats", "--compute", "--db", db])
    assert res.exit_code == 0 and "real-time" in res.stdout and "GFLOPs/ep" in res.stdout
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
    assert out["compute"]["B0"]["1"]["gflops_per_call"] is None and out["compute"]["B0"]["1"]["realtime"] is None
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
