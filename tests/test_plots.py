"""smolmamba_cli.report.figures and `smva plot`: the PNGs are written, whole and of a sensible size."""

from __future__ import annotations

import pytest
from helpers.png import png_size
from helpers.records import HAND_TABLE, hand_records, make_records
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.text import Text
from typer.testing import CliRunner

from smolmamba_cli.analysis.robustness import registry_perturbations, robustness
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize, task_rates
from smolmamba_cli.cli import app
from smolmamba_cli.report.figures import DPI, OVERALL_FILE, SUITES_FILE, overall_figure, suites_figure, write_figures
from smolmamba_cli.report.robustness import robustness_figure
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
    summary = summarize(hand_records(table))
    paths = write_figures(summary, tmp_path)
    assert [p.name for p in paths] == [OVERALL_FILE, SUITES_FILE]
    assert all(png_size(p)[0] > 400 for p in paths)
    fig = suites_figure(summary)
    assert [ax.get_title() for ax in fig.axes if ax.get_visible()] == ["Spatial", "Goal", "Long"]  # 3 of 2x2
    assert not any(t.get_text().startswith(("+", "−")) for ax in fig.axes for t in ax.texts)  # no pair, no gap


def test_cli_plot(tmp_path):
    db = tmp_path / "hand.db"
    with Store(db) as store:
        store.add_records(hand_records())
    out = tmp_path / "figs" / "new"
    result = CliRunner().invoke(app, ["plot", "--db", str(db), "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert f"wrote {out / OVERALL_FILE}" in result.stdout.replace("\n", "")
    assert png_size(out / SUITES_FILE)


# ------------------------------------------------------------------------------------------- layout

SUITES = ("libero_spatial", "libero_object", "libero_goal", "libero_10")


def _low_rates(n_suites: int) -> dict:
    """Both models at 1/10 at N=1: a +0.0 gap label at 10%, where a lower-left legend would sit."""
    return {
        (m, s, suite, t): {1: 1, 50: 5 if m == "M1" else 4}
        for m in ("B0", "M1")
        for s in (0, 1)
        for suite in SUITES[:n_suites]
        for t in (0, 1)
    }


def _layout_problems(fig) -> list[str]:
    """What is drawn outside the figure (a title cut off), and gap labels that overlap a legend."""
    renderer = FigureCanvasAgg(fig).get_renderer()
    fig.draw(renderer)  # runs the constrained layout
    box, problems = fig.bbox, []
    ticks = {  # drawn only inside the axis' limits, so the tick of 120 on a 0-105 axis is no problem
        label
        for ax in fig.axes
        for axis in (ax.xaxis, ax.yaxis)
        for tick in axis.get_major_ticks() + axis.get_minor_ticks()
        for label in (tick.label1, tick.label2)
    }
    texts = [
        t
        for t in fig.findobj(Text)
        if t not in ticks and t.get_visible() and t.get_text() and (t.axes is None or t.axes.get_visible())
    ]
    titles = [fig.get_suptitle(), *(ax.get_title() for ax in fig.axes if ax.get_visible())]
    assert {t for t in titles if t} <= {t.get_text() for t in texts}  # every title is checked
    for t in texts:
        e = t.get_window_extent(renderer)
        if e.x0 < box.x0 - 0.5 or e.x1 > box.x1 + 0.5 or e.y0 < box.y0 - 0.5 or e.y1 > box.y1 + 0.5:
            problems.append(f"outside the figure: {t.get_text()!r}")
    legends = [*fig.legends, *(ax.get_legend() for ax in fig.axes if ax.get_legend())]
    assert legends
    for ax in fig.axes:
        for label in ax.texts:
            e = label.get_window_extent(renderer)
            problems += [
                f"under the legend: {label.get_text()!r}" for g in legends if e.overlaps(g.get_window_extent(renderer))
            ]
    return problems


@pytest.mark.parametrize("n_suites", [1, 2, 3, 4])
def test_titles_fit_and_gap_labels_clear_the_legend(n_suites):
    summary = summarize(hand_records(_low_rates(n_suites), trials=10))
    for fig in (overall_figure(summary, ("B0", "M1")), suites_figure(summary, ("B0", "M1"))):
        labels = [t.get_text() for ax in fig.axes for t in ax.texts]
        assert "+0.0" in labels
        assert _layout_problems(fig) == []


@pytest.mark.parametrize("families", [("lan",), ("lan", "swap"), ("lan", "swap", "task", "object")])
def test_robustness_figure_fits_any_number_of_families(families):
    suites = ("libero_goal", *(f"libero_goal_{f}" for f in families))
    records = make_records(models=("B0", "M1"), suites=suites, tasks=(0, 1), horizons=(1, 50))
    rob = robustness(task_rates(records), registry_perturbations(list(suites)), InferenceSpec(resamples=50, seed=0))
    fig = robustness_figure(rob)
    assert [ax.get_title().split(" (")[0] for ax in fig.axes] == list(families)
    assert _layout_problems(fig) == []


def test_cli_plot_suites(tmp_path):
    db = tmp_path / "hand.db"
    with Store(db) as store:
        store.add_records(hand_records())
    for suites, panels in ((None, 2), ("libero_goal", 1)):
        out = tmp_path / f"figs{panels}"
        args = ["plot", "--db", str(db), "--out", str(out)] + (["--suites", suites] if suites else [])
        result = CliRunner().invoke(app, args)
        assert result.exit_code == 0, result.output
        assert png_size(out / SUITES_FILE)[0] == panels * 5 * DPI  # a 5-inch panel per suite, side by side
    # No perturbed suite: the refusal names a flag that `smva plot` has.
    for extra in ([], ["--suites", "libero_goal,libero_goal_lan"]):
        result = CliRunner().invoke(
            app, ["plot", "--db", str(db), "--out", str(tmp_path / "r"), "--robustness", *extra]
        )
        assert "(--suites must include both, e.g. all,pro:all)" in str(result.exception)
        assert not (tmp_path / "r").exists()
