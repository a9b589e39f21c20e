"""`smva export stats`: the aggregated tables as JSON, CSV or LaTeX, the same numbers as `smva stats`."""

from __future__ import annotations

import csv
import io
import json

from helpers.cli import smva as _smva
from helpers.records import hand_records
from typer.testing import CliRunner

from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report.formats import CSV_FIELDS
from smolmamba_cli.report.latex import render


def _export(db, *args) -> str:
    result = CliRunner().invoke(app, ["export", "stats", "--db", db, *args])
    assert result.exit_code == 0, result.output
    return result.stdout


def test_json_is_the_stats_json(hand_db):
    paired = ["--paired", "--seed", "7"]
    stats = CliRunner().invoke(app, ["stats", "--db", hand_db, "--json", *paired]).stdout
    assert json.loads(_export(hand_db, *paired)) == json.loads(stats)
    assert json.loads(_export(hand_db, "--format", "json", "--models", "M1"))["models"] == ["M1"]


def test_csv_long_table(hand_db):
    rows = list(csv.DictReader(io.StringIO(_export(hand_db, "--format", "csv", "--paired", "--seed", "7"))))
    assert tuple(rows[0]) == CSV_FIELDS
    by = {(r["table"], r["suite"], r["model"], r["horizon"]): r for r in rows}
    cell = by[("suite", "libero_goal", "B0", "50")]
    assert (float(cell["mean"]), float(cell["std"]), cell["seeds"], cell["ci_low"]) == (37.5, 0.0, "2", "")
    assert float(by[("overall", "", "M1", "1")]["mean"]) == 78.125
    paired = by[("paired", "", "M1-B0", "50")]
    assert [float(paired[k]) for k in ("mean", "ci_low", "ci_high")] == [21.875, 15.625, 25.0]
    assert paired["n_tasks"] == "4"
    assert {r["model"]: float(r["mean"]) for r in rows if r["table"] == "drop"} == {"B0": 40.625, "M1": 15.625}
    # suite cells, overall cells, paired, drops, the interaction, McNemar per horizon, pooled suite and overall rates
    assert len(rows) == 2 * 2 * 2 + 2 * 2 + 2 + 2 + 1 + 2 + 2 * 2 * 2 + 2 * 2
    inter = by[("interaction", "", "M1-B0", "1-50")]
    assert [float(inter[k]) for k in ("mean", "ci_low", "ci_high", "p")] == [-25.0, -34.375, -15.625, 0.125]
    assert (by[("mcnemar", "", "M1-B0", "50")]["b"], by[("mcnemar", "", "M1-B0", "50")]["c"]) == ("0", "7")
    pooled = by[("pooled_suite", "libero_goal", "B0", "50")]
    assert (pooled["successes"], pooled["trials"], float(pooled["mean"])) == ("6", "16", 37.5)


def test_latex_to_a_file(hand_db, tmp_path):
    out = tmp_path / "t.tex"
    result = CliRunner().invoke(app, ["export", "stats", "--db", hand_db, "-f", "latex", "--out", str(out)])
    assert result.exit_code == 0 and f"wrote {out}" in result.stdout
    assert out.read_text() == render(summarize(hand_records()))
    assert [p.name for p in tmp_path.iterdir()] == ["t.tex"]  # written whole, no temp file left


def test_bad_format_is_one_line_exit_2(hand_db):
    proc = _smva("export", "stats", "--db", hand_db, "--format", "xml")
    assert proc.returncode == 2
    assert proc.stderr.strip() == "error: unknown format 'xml' (known: json, csv, latex, markdown)"
