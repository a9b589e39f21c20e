"""smolmamba_cli.report.latex: the paper's two booktabs tables, checked cell by cell and compiled with pdflatex."""

from __future__ import annotations

import re
import shutil

import pytest
from helpers.latex import assert_latex_compiles
from helpers.records import HAND_TABLE, hand_records
from typer.testing import CliRunner

from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report.latex import cell, escape, render, signed
from smolmamba_cli.report.tables import Count, Mean, MeanStd, PlusMinus, PValue, Rate, Signed
from smolmamba_cli.results.store import Store


@pytest.fixture(scope="module")
def summary():
    return summarize(hand_records(), InferenceSpec(resamples=10_000, seed=7), pair=("B0", "M1"))


def _row(tex: str, label: str) -> str:
    return next(line for line in tex.splitlines() if line.startswith(label))


def _columns(spec: str) -> int:
    return sum(ch in "lcr" for ch in spec)


def test_table_1_rows(summary):
    tex = render(summary)
    assert r"Horizon & B0 & M1 & M1$-$B0 [95\% CI] \\" in tex
    assert _row(tex, "$N=1$ ") == r"$N=1$ & $\mathbf{81.2 \pm 0.0}$ & $78.1 \pm 3.1$ & $-3.1$ $[-12.5, +6.2]$ \\"
    assert _row(tex, "$N=50$ ") == r"$N=50$ & $40.6 \pm 3.1$ & $\mathbf{62.5 \pm 0.0}$ & $+21.9$ $[+15.6, +25.0]$ \\"
    assert _row(tex, "$N{=}1") == r"$N{=}1 \rightarrow 50$ drop & 40.6 & \textbf{15.6} & $-25.0$ \\"
    assert r"\label{tab:horizon}" in tex and "over 2 suites, 4 tasks" in tex and "over the 4 tasks" in tex


def test_table_2_rows(summary):
    tex = render(summary)
    # A tie (Spatial N=1) is bold on both sides.
    assert _row(tex, "Spatial") == (
        r"Spatial & $\mathbf{81.2 \pm 6.2}$ & $\mathbf{81.2 \pm 6.2}$ & "
        r"$43.8 \pm 6.2$ & $\mathbf{62.5 \pm 0.0}$ & $+18.8$ \\"
    )
    assert _row(tex, "Goal") == (
        r"Goal & $\mathbf{81.2 \pm 6.2}$ & $75.0 \pm 0.0$ & $37.5 \pm 0.0$ & "
        r"$\mathbf{62.5 \pm 0.0}$ & $+25.0$ \\"
    )
    # The Average row has means only, like the paper.
    assert _row(tex, "Average") == r"Average & \textbf{81.2} & 78.1 & 40.6 & \textbf{62.5} & $+21.9$ \\"
    assert r"\multicolumn{2}{c}{$N=1$} & \multicolumn{2}{c}{$N=50$} & gap \\" in tex
    assert r"\cmidrule(lr){2-3}\cmidrule(lr){4-5}" in tex and r"\label{tab:grid}" in tex


def test_every_row_fills_its_tabular(summary):
    for tex in (render(summary), render(summarize(hand_records()))):  # with and without the pairing
        assert tex.count("{") == tex.count("}")
        for block in re.findall(r"\\begin\{tabular\}\{([^}]*)\}(.*?)\\end\{tabular\}", tex, re.S):
            spec, body = block
            for line in body.strip().splitlines():
                if not line.endswith(r"\\"):
                    continue  # booktabs rules
                spans = sum(int(n) - 1 for n in re.findall(r"\\multicolumn\{(\d+)\}", line))
                assert line.count("&") + 1 + spans == _columns(spec), line
        for rule in (r"\toprule", r"\midrule", r"\bottomrule"):
            assert rule in tex


def test_unpaired_tables_have_no_difference_column():
    tex = render(summarize(hand_records()))
    assert "CI]" not in tex and "gap" not in tex and r"\begin{tabular}{lcc}" in tex


def test_any_number_of_models_missing_cells_and_escaping():
    table = dict(HAND_TABLE)
    table |= {("X_2&", 0, suite, task): {1: 1} for (_, _, suite, task) in HAND_TABLE}  # one seed, N=1 only
    tex = render(summarize(hand_records(table)))
    assert r"X\_2\&" in tex and "X_2&" not in tex
    assert _row(tex, "$N=50$ ").endswith(r"& -- \\")  # X_2& has no N=50 cell
    assert "1--2 seeds" in tex


def test_helpers():
    assert (
        escape(r"a_b%c$d#e&f{g}h~i^j\k")
        == r"a\_b\%c\$d\#e\&f\{g\}h\textasciitilde{}i\textasciicircum{}j\textbackslash{}k"
    )
    assert [signed(x) for x in (3.04, -0.04, 0.0, -7.56)] == ["+3.0", r"\phantom{+}0.0", r"\phantom{+}0.0", "-7.6"]


def test_number_cells_in_latex():
    cells = [MeanStd(81.25, 6.25, bold=True), Mean(15.6, bold=True), Signed(0.0, (-3.1, 6.2)), Rate(76.4, 73.9, 78.7)]
    cells += [PValue(0.0004), Count(12), PlusMinus(3.94)]
    assert [cell(c) for c in cells] == [
        r"$\mathbf{81.2 \pm 6.2}$",
        r"\textbf{15.6}",
        r"$\phantom{+}0.0$ $[-3.1, +6.2]$",
        "$76.4$ $[73.9, 78.7]$",
        "$<0.001$",
        "12",
        r"$\pm3.9$",
    ]


def test_cli_writes_the_file(tmp_path, summary):
    db = tmp_path / "hand.db"
    with Store(db) as store:
        store.add_records(hand_records())
    out = tmp_path / "tables.tex"
    result = CliRunner().invoke(
        app, ["stats", "--db", str(db), "--format", "latex", "--paired", "--seed", "7", "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert out.read_text() == render(summary) and f"wrote {out}" in result.stdout
    result = CliRunner().invoke(app, ["stats", "--db", str(db), "--format", "latex"])
    assert result.stdout == render(summarize(hand_records()))


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed (texlive-latex-recommended)")
def test_compiles_with_pdflatex(tmp_path, summary):
    (tmp_path / "tables.tex").write_text(render(summary))
    assert_latex_compiles(tmp_path, "tables.tex")
