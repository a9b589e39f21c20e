"""`smva report`: the HTML page and its Markdown twin from a database, checked in a real headless Chromium."""

from __future__ import annotations

import base64
import dataclasses
import io
import json
import os
import re
import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from helpers.figures import overlapping_tick_labels
from helpers.records import make_records
from rich.console import Console
from typer.testing import CliRunner

from smolmamba_cli.analysis.probe import curve_rows, frame_errors, position_curves
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.cli import app
from smolmamba_cli.report import html, latex, markdown, page
from smolmamba_cli.report.paper import paper_tables
from smolmamba_cli.report.tables import plain
from smolmamba_cli.report.terminal import print_table
from smolmamba_cli.results.store import Store
from smolmamba_cli.training.log import TrainingLog

PNG = b"\x89PNG\r\n\x1a\n"
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _outcome(model, seed, suite, task, horizon, trial):
    # M1 holds up at the long horizon, B0 does not; varied enough for non-zero spreads and CIs.
    p = 0.8 - (0.4 if model == "B0" and horizon == 50 else 0.1) * (horizon == 50) + 0.05 * (task % 2)
    return np.random.default_rng([seed, task, horizon, trial, ord(model[0]), len(suite)]).random() < p


@pytest.fixture(scope="module")
def db(tmp_path_factory):
    """Two models x 2 seeds on two suites, one rollout missing (a `smva stats` warning), a probe curve
    of each B0 seed, and a training log for B0 seed 0; and a LIBERO-PRO suite, which the paper's tables
    leave out (the records returned are the base suites' only)."""
    d = tmp_path_factory.mktemp("db")
    records = make_records(
        models=("B0", "M1"),
        seeds=(0, 1),
        suites=("libero_object", "libero_goal"),
        tasks=(0, 1, 2),
        horizons=(1, 50),
        trials=(0, 1, 2),
        success=_outcome,
    )
    store = Store(d / "r.db")
    store.add_records(records[1:])
    store.add_records(make_records(models=("B0", "M1"), suites=("libero_goal_lan",), tasks=(0, 1), horizons=(1, 50)))
    out = d / "train" / "B0_seed0"
    (out / "checkpoints" / "000040" / "pretrained_model").mkdir(parents=True)
    log = TrainingLog(out)
    for step in range(1, 41):
        log.append({"step": step, "loss": 2.0 / step**0.5, "lr": 1e-3})
    store.update_run(store.find_run("B0", 0).id, checkpoint=str(out / "checkpoints" / "000040" / "pretrained_model"))
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        target = rng.uniform(-1, 1, (6, 50, 7))
        pred = target[:, None] + rng.normal(0, 0.1, (6, 2, 50, 7)) * np.linspace(0.5, 2, 50)[None, None, :, None]
        rows = curve_rows(position_curves(frame_errors(pred, target), resamples=200, seed=0), samples=2, probe_seed=0)
        store.replace_probe(store.find_run("B0", seed).id, "/data/tiny-libero-v2", "all", rows)
    store.close()
    return d / "r.db", records[1:]


@pytest.fixture(scope="module")
def report_dir(db, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    result = CliRunner().invoke(app, ["report", "--db", str(db[0]), "--out", str(out), "--resamples", "300"])
    assert result.exit_code == 0, result.output
    assert f"wrote {out / 'report.html'}" in result.output and f"wrote {out / 'report.md'}" in result.output
    return out


def test_page_holds_the_tables_warnings_provenance_and_commands(db, report_dir):
    text, md = (report_dir / "report.html").read_text(), (report_dir / "report.md").read_text()
    summary = summarize(db[1], InferenceSpec(resamples=300, seed=0), pair=("B0", "M1"))
    assert summary.warnings  # the missing rollout
    for table in paper_tables(summary):  # every cell of both tables, CIs included
        assert f"<caption>{table.title}</caption>" in text and f"**{table.title}**" in md
        for row in (r for section in table.sections for r in section):
            for cell in row:
                assert html.escape(plain(cell)) in text and markdown.escape(plain(cell)) in md
    for warning in summary.warnings:
        assert html.escape(warning) in text and markdown.escape(warning) in md
    assert markdown.escape("The database also holds 1 other suite(s) (libero_goal_lan), left out") in md
    assert "Evaluation protocols of the rollouts" in text and "not recorded" in text
    assert "Runs (training)" in md and "| B0 | 0 |" in md

    # The tables' command, run as printed, gives the page's numbers.
    (cmd,) = re.findall(r"<pre><code>(smva stats [^<]*--seed 0)</code></pre>", text)
    args = shlex.split(cmd.replace("&#x27;", "'"))[1:]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    m1_b0 = paper_tables(summary)[0].sections[0][-1][-1]  # M1−B0 at the longest horizon, with its CI
    assert plain(m1_b0) in result.output


def _section(md: str, start: str, end: str) -> str:
    return md[md.index(start) + len(start) : md.index(end)]


def test_every_table_is_what_its_command_prints(db, report_dir, tmp_path, monkeypatch):
    """Each command printed under the tables, run as printed, gives the page's tables byte for byte."""
    md = (report_dir / "report.md").read_text()
    tables_md = _section(md, "## Tables\n\n", "\n\nReproduce")
    commands = re.findall(r"```sh\n(smva stats [^\n]*)\n```", _section(md, "\n\nReproduce", "## Figures"))
    assert [c.split("--seed 0")[1] for c in commands] == ["", " --format markdown", " --format latex --out tables.tex"]
    monkeypatch.chdir(tmp_path)  # the LaTeX command writes tables.tex here
    printed = []
    for cmd in commands:
        result = CliRunner().invoke(app, shlex.split(cmd)[1:])
        assert result.exit_code == 0, result.output
        printed.append(result.stdout)
    terminal, markdown_text, _ = printed
    assert markdown_text == tables_md + "\n"
    report = page.build(page.ReportOptions(db=str(db[0]), spec=InferenceSpec(resamples=300)), tmp_path / "again")
    assert [t.title for t in report.tables] == [
        "Mean success rate (%) over 2 suites, 6 tasks",
        "Per-suite success rate (%)",
        "Paired comparison, M1 vs B0",
        "Pooled success rate (%) with Wilson score 95% intervals",
    ]
    assert markdown.tables_markdown(report.tables) == tables_md + "\n"  # the page holds these tables
    for table in report.tables:  # each table on its own, in the order of the page
        assert markdown.table_markdown(table) in markdown_text
        notes = [line for line in markdown.table_markdown(table).splitlines() if re.match(r"\*[^*]", line)]
        assert notes and len(set(notes)) == len(notes), notes  # a caption made of the notes is not repeated
    buf = io.StringIO()
    for table in report.tables:
        print_table(Console(file=buf, color_system=None, force_terminal=False), table)
    assert terminal == buf.getvalue()
    tex = (tmp_path / "tables.tex").read_text()
    assert tex.endswith("\n".join(latex.render_table(t) for t in report.tables))


def test_the_tables_command_carries_the_whole_spec(db, tmp_path):
    spec = InferenceSpec(resamples=200, seed=5, bootstrap="tasks+seeds", interval="exact")
    report = page.build(page.ReportOptions(db=str(db[0]), spec=spec), tmp_path / "spec")
    assert "--bootstrap tasks+seeds --interval exact" in report.tables_command
    result = CliRunner().invoke(app, shlex.split(report.markdown_command)[1:])
    assert result.exit_code == 0, result.output
    assert result.stdout == markdown.tables_markdown(report.tables)


def test_html_is_self_contained_and_markdown_references_its_pngs(report_dir):
    text = (report_dir / "report.html").read_text()
    assert not re.findall(r"""(?:src|href)\s*=\s*["'](?!data:)""", text)  # nothing outside the file
    assert "<script" not in text and "http://" not in text and "https://" not in text
    images = re.findall(r'<img alt="([^"]*)" src="data:image/png;base64,([^"]+)"', text)
    titles = [alt for alt, _ in images]
    assert titles == [
        "Success rate vs execution horizon",
        "Success rate vs execution horizon, per suite",
        "Success per task",
        "Training loss",
        "Chunk error vs position on tiny-libero-v2, episodes all",
    ]
    assert all(base64.b64decode(data).startswith(PNG) for _, data in images)
    md = (report_dir / "report.md").read_text()
    files = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", md)
    assert len(files) == 5 and all((report_dir / f).read_bytes().startswith(PNG) for f in files)
    assert "smva plot --loss" in md and "smva probe --db" in md and "--episodes all" in md


def test_without_the_pair_the_page_says_so(db, tmp_path):
    html_path, _ = page.write(
        page.ReportOptions(db=str(db[0]), models=["M1"], spec=InferenceSpec(resamples=100)), tmp_path / "lib"
    )
    text = html_path.read_text()
    # The library names its options; `smva report` the flags.
    assert "No paired comparison: B0 and M1 are not both in the data (models: M1); choose two of them with " in text
    assert "with baseline and candidate." in text and "M1−B0" not in text
    args = ["report", "--db", str(db[0]), "--models", "M1", "--resamples", "100", "--out", str(tmp_path / "cli")]
    assert CliRunner().invoke(app, args).exit_code == 0
    assert "choose two of them with --baseline and --candidate." in (tmp_path / "cli" / "report.md").read_text()


def test_refusals(tmp_path):
    empty = tmp_path / "empty.db"
    Store(empty).close()
    result = CliRunner().invoke(app, ["report", "--db", str(empty), "--out", str(tmp_path / "out")])
    assert result.exit_code != 0 and "no rollouts of the four base suites in" in str(result.exception)
    assert not (tmp_path / "out").exists()
    result = CliRunner().invoke(app, ["report", "--db", str(tmp_path / "none.db"), "--out", str(tmp_path / "out")])
    assert "no database at" in str(result.exception) and not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------------- in a real browser

# Injected into a copy of the page, before anything else: records script errors and each image's state.
PROBE = """<script>
window.__errors = [];
window.addEventListener("error", e => window.__errors.push(String(e.message || e.type)), true);
window.addEventListener("load", () => {
  const imgs = [...document.images].map(i => ({alt: i.alt, complete: i.complete, width: i.naturalWidth}));
  document.body.setAttribute("data-images", JSON.stringify(imgs));
  document.body.setAttribute("data-errors", JSON.stringify(window.__errors));
  // What sticks out to the right of the window: the page's width, and each element past the edge.
  const wide = [...document.body.querySelectorAll("*")].filter(e => e.getBoundingClientRect().right > innerWidth + 0.5);
  document.body.setAttribute("data-overflow", JSON.stringify({
    window: innerWidth, page: document.documentElement.scrollWidth,
    elements: wide.slice(0, 5).map(e => e.tagName + " " + Math.round(e.getBoundingClientRect().right)),
  }));
});
</script>"""


def chromium(*args, profile):
    return subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--no-first-run",
            "--hide-scrollbars",
            f"--user-data-dir={profile}",
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.skipif(CHROMIUM is None and not os.environ.get("CI"), reason="chromium not installed (make setup)")
def test_chromium_renders_every_image_without_errors(report_dir, tmp_path):
    assert CHROMIUM, "chromium missing: `make setup` installs it"
    probe = tmp_path / "probe.html"
    probe.write_text((report_dir / "report.html").read_text().replace("<head>", "<head>" + PROBE, 1))
    r = chromium(
        "--window-size=1280,2000", "--virtual-time-budget=10000", "--dump-dom", probe.as_uri(), profile=tmp_path / "p1"
    )
    body = re.search(r"<body([^>]*)>", r.stdout)
    assert body, r.stderr[-2000:]
    attrs = {k: json.loads(v.replace("&quot;", '"')) for k, v in re.findall(r'data-(\w+)="([^"]*)"', body.group(1))}
    assert attrs["errors"] == []
    assert len(attrs["images"]) == 5
    assert all(i["complete"] and i["width"] > 100 for i in attrs["images"]), attrs["images"]
    # At 1280 px nothing is wider than the window: no horizontal scrolling (wide tables scroll in their box).
    overflow = attrs["overflow"]
    assert overflow["window"] == 1280 and overflow["page"] <= 1280 and overflow["elements"] == [], overflow

    shot = tmp_path / "shot.png"
    r = chromium(
        "--window-size=1200,2400",
        f"--screenshot={shot}",
        (report_dir / "report.html").as_uri(),
        profile=tmp_path / "p2",
    )
    assert shot.is_file(), r.stderr[-2000:]
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("L"))
    assert pixels.shape == (2400, 1200)
    assert (pixels < 128).mean() > 0.01 and (pixels > 200).mean() > 0.5  # text and figures on a white page
    shutil.copy(shot, report_dir / "screenshot.png")  # kept beside the report, for a look


def test_no_report_figure_has_overlapping_tick_labels(db, tmp_path, monkeypatch):
    """Every figure `smva report` draws, the frontier's log axis among them (a third model with FLOP counts
    whose costs span less than a decade, where matplotlib labels every minor tick)."""
    from matplotlib.figure import Figure

    drawn = {}
    save = Figure.savefig
    monkeypatch.setattr(
        Figure, "savefig", lambda fig, path, **kw: (drawn.setdefault(str(path), fig), save(fig, path, **kw))
    )
    copy = tmp_path / "r.db"
    shutil.copy(db[0], copy)
    measured = [
        # 0.455 and 0.32 GFLOPs per step: the default labels 3, 3.2, ..., 4.8 x 10^-1 run into each other.
        dataclasses.replace(
            r, steps=100, policy_calls=-(-100 // r.horizon), flops_per_call=(3.5e9, 3.2e9)[r.horizon > 8]
        )
        for r in make_records(models=("M2",), suites=("libero_goal",), horizons=(8, 10))
    ]
    with Store(copy) as store:
        store.add_records(measured)
    result = CliRunner().invoke(app, ["report", "--db", str(copy), "--out", str(tmp_path / "out"), "--resamples", "50"])
    assert result.exit_code == 0, result.output
    # Each PNG of the page was drawn once, under the atomic writer's temporary name ".NAME.png.XXXX.png".
    names = sorted(Path(p).name[1:].split(".png")[0] + ".png" for p in drawn)
    assert names == sorted(p.name for p in (tmp_path / "out").glob("*.png")) and "frontier.png" in names
    assert {n: overlapping_tick_labels(fig) for n, fig in drawn.items()} == {n: [] for n in drawn}


def test_every_figure_is_what_its_command_draws(report_dir, tmp_path):
    """The plot command under the report's figures, run as printed into another dir, draws the same PNGs."""
    md = (report_dir / "report.md").read_text()
    (cmd,) = set(re.findall(r"```sh\n(smva plot --db [^\n]*)\n```", md))
    args = shlex.split(cmd)[1:]
    assert args[args.index("--out") + 1] == str(report_dir)
    args[args.index("--out") + 1] = str(tmp_path)
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    drawn = sorted(p.name for p in tmp_path.iterdir())
    assert drawn == sorted(["success_vs_horizon.png", "success_vs_horizon_per_suite.png", "success_per_task.png"])
    for name in drawn:
        assert (tmp_path / name).read_bytes() == (report_dir / name).read_bytes(), name
