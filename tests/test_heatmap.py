"""smolmamba_cli.report.heatmap and `smva plot --per-task`: the matrix behind the picture, and the PNG itself."""

from __future__ import annotations

import dataclasses

import numpy as np
from helpers.png import png_size
from helpers.records import HAND_TABLE, hand_records
from typer.testing import CliRunner

from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report.figures import OVERALL_FILE, SUITES_FILE
from smolmamba_cli.report.heatmap import PER_TASK_FILE, plot_per_task, success_matrix, task_label, task_order
from smolmamba_cli.results.store import Store


def test_matrix_rows_are_tasks_in_suite_order_and_columns_model_by_horizon():
    summary = summarize(hand_records())
    tasks = task_order(summary)
    assert tasks == [("libero_spatial", 0), ("libero_spatial", 1), ("libero_goal", 0), ("libero_goal", 1)]
    grid, columns = success_matrix(summary, tasks)
    assert columns == [("B0", 1), ("M1", 1), ("B0", 50), ("M1", 50)]
    # Each cell: the task's rate averaged over seeds, e.g. B0 spatial task 0 at N=1 is (4/4 + 3/4) / 2.
    np.testing.assert_allclose(grid[0], [87.5, 100, 50, 75])
    np.testing.assert_allclose(grid[3], [62.5, 62.5, 12.5, 37.5])


def test_a_model_missing_a_task_leaves_a_gap():
    table = {k: v for k, v in HAND_TABLE.items() if not (k[0] == "M1" and k[3] == 1)}
    summary = summarize(hand_records(table))
    grid, _ = success_matrix(summary, task_order(summary))
    assert np.isnan(grid[1, 1]) and not np.isnan(grid[1, 0])


def test_labels_fall_back_to_suite_and_index():
    names = {("libero_goal", 0): "open the middle drawer of the cabinet"}
    assert task_label(("libero_goal", 0), names) == "open the middle drawer of the cabinet"
    assert task_label(("libero_spatial", 3), names) == "Spatial task 3"
    assert task_label(("libero_90", 3), names) == "libero_90 task 3"


def test_png_grows_with_the_tasks(tmp_path):
    small = plot_per_task(summarize(hand_records()), {}, tmp_path / "a.png", ("B0", "M1"))
    table = HAND_TABLE | {(m, s, "libero_10", t): {1: 2, 50: 1} for m in ("B0", "M1") for s in (0, 1) for t in range(8)}
    big = plot_per_task(summarize(hand_records(table)), {}, tmp_path / "b.png")
    (w1, h1), (w2, h2) = png_size(small), png_size(big)
    assert h2 > h1 + 8 * 20 and w1 > w2  # 8 more rows; no gap panel without a pair
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.png"]  # no temp files left


def test_cli_plot_per_task(tmp_path):
    db = tmp_path / "hand.db"
    named = [dataclasses.replace(r, task_name=f"do thing {r.task_id} in {r.suite}") for r in hand_records()]
    with Store(db) as store:
        store.add_records(named)
        assert store.task_names()[("libero_goal", 1)] == "do thing 1 in libero_goal"
    out = tmp_path / "figs"
    result = CliRunner().invoke(app, ["plot", "--db", str(db), "--out", str(out), "--per-task"])
    assert result.exit_code == 0, result.output
    assert f"wrote {out / PER_TASK_FILE}" in result.stdout.replace("\n", "")
    width, height = png_size(out / PER_TASK_FILE)
    assert 1000 <= width <= 3000 and 300 <= height <= 3000
    result = CliRunner().invoke(app, ["plot", "--db", str(db), "--out", str(tmp_path / "plain")])
    assert result.exit_code == 0, result.output
    assert sorted(p.name for p in (tmp_path / "plain").iterdir()) == sorted([OVERALL_FILE, SUITES_FILE])
