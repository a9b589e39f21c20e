"""smolmamba_cli.report.figures and `smva plot`: the PNGs are written, whole and of a sensible size."""

from __future__ import annotations

from conftest import HAND_TABLE, hand_records, png_size
from typer.testing import CliRunner

from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report.figures import OVERALL_FILE, SUITES_FILE, write_figures
from smolmamba_cli.results.store import Store


def test_figures_are_valid_pngs(tmp_path):
    paths = write_figures(summarize(hand_records()), tmp_path, pair=("B0", "M1"))
    assert [p.name for p in paths] == [OVERALL_FILE, SUITES_FILE]
    width, height = png_size(paths[0])
    assert 600 <= width <= 2000 and 400 <= height <= 1500
    width, height = png_size(paths[1])
    assert 1000 <= width <= 3000 and 400 <= height <= 3000
    assert all(p.stat().st_size > 10_000 for p in paths)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted([OVERALL_FILE, SUITES_FILE])  # no temp files


def test_odd_number_of_suites_and_no_pair(tmp_path):
    table = HAND_TABLE | {("B0", 0, "libero_10", 0): {1: 2, 50: 1}}
    paths = write_figures(summarize(hand_records(table)), tmp_path)
    assert all(png_size(p) for p in paths)


def test_cli_plot(tmp_path):
    db = tmp_path / "hand.db"
    with Store(db) as store:
        store.add_records(hand_records())
    out = tmp_path / "figs" / "new"
    result = CliRunner().invoke(app, ["plot", "--db", str(db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out / OVERALL_FILE}" in result.stdout.replace("\n", "")
    assert png_size(out / SUITES_FILE)
