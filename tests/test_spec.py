"""The inference spec (its defaults are the flags'), the store selection as a library call, and the format
dispatch of `smva stats` and `smva export stats` (report.output) called without the CLI."""

import io
import json

import pytest
import typer
from helpers.records import hand_records, make_records
from rich.console import Console

from smolmamba_cli.analysis.robustness import registry_perturbations, robustness, to_json
from smolmamba_cli.analysis.selection import Selection, robustness_selection, summarize_selection
from smolmamba_cli.analysis.spec import PLANNING, InferenceSpec
from smolmamba_cli.analysis.stats import summarize, task_rates
from smolmamba_cli.cli import app
from smolmamba_cli.errors import ParamError, UserError, naming_flags
from smolmamba_cli.report.formats import render
from smolmamba_cli.report.output import show_robustness, show_sequential, show_summary
from smolmamba_cli.report.terminal import render_plain
from smolmamba_cli.results.store import Store

FLAGS = {"resamples": "--resamples", "level": "--ci", "seed": "--seed", "bootstrap": "--bootstrap"}


def _defaults(*path: str) -> dict:
    command = typer.main.get_command(app)
    for name in path:
        command = command.commands[name]
    return {opt: p.default for p in command.params for opt in p.opts}


@pytest.mark.parametrize(
    "path,spec,fields",
    [
        (("stats",), InferenceSpec(), ("resamples", "level", "seed", "bootstrap", "interval")),
        (("export", "stats"), InferenceSpec(), ("resamples", "level", "seed", "bootstrap", "interval")),
        (("report",), InferenceSpec(), ("resamples", "level", "seed")),
        (("power",), PLANNING, ("level", "bootstrap")),
    ],
)
def test_each_commands_flags_default_to_the_spec(path, spec, fields):
    defaults = _defaults(*path)
    for field in fields:
        assert defaults[FLAGS.get(field, "--" + field)] == getattr(spec, field), (path, field)


@pytest.mark.parametrize(
    "bad,message",
    [
        ({"resamples": 0}, "resamples must be >= 1"),
        ({"level": 1.0}, "level must be between 0 and 1"),
        ({"bootstrap": "seeds"}, "bootstrap must be one of tasks, tasks+seeds"),
        ({"interval": "jeffreys"}, "interval must be one of wilson, exact"),
    ],
)
def test_a_bad_spec_names_its_field(bad, message):
    with pytest.raises(ParamError, match=message.replace("+", r"\+")):
        InferenceSpec(**bad).check()
    with naming_flags({"level": "--ci"}), pytest.raises(ParamError, match="^--"):
        InferenceSpec(**bad).check()


def test_a_summary_keeps_its_spec_and_cites_it():
    spec = InferenceSpec(resamples=500, level=0.9, seed=4, bootstrap="tasks+seeds", interval="exact")
    summary = summarize(hand_records(), spec, pair=("B0", "M1"))
    assert summary.spec == spec and summary.paired[50].resamples == 500
    methods = summary.methods()
    assert (methods["resamples"], methods["level"], methods["seed"], methods["bootstrap"], methods["interval"]) == (
        500,
        0.9,
        4,
        "tasks+seeds",
        "exact",
    )


@pytest.fixture
def db(tmp_path):
    path = str(tmp_path / "r.db")
    suites = ("libero_goal", "libero_goal_lan", "libero_spatial")
    with Store(path) as store:
        store.add_records(
            make_records(
                models=("B0", "M1"),
                suites=suites,
                tasks=(0, 1),
                horizons=(1, 25),
                success=lambda m, s, su, t, h, k: not (m == "B0" and su == "libero_goal_lan" and h == 25),
            )
        )
    return path


def test_a_selection_is_a_library_call(db):
    summary, others = summarize_selection(db, Selection(models=["M1", "B0"], horizons=[25]), pair=("B0", "M1"))
    assert summary.models == ["M1", "B0"] and summary.horizons == [25] and others == ["libero_goal_lan"]
    assert set(summary.suites) == {"libero_goal", "libero_spatial"}


def test_robustness_of_a_selection_loads_the_base_suites(db):
    spec = InferenceSpec(resamples=200, seed=3)
    # Only the perturbed suite is named: its base suite's rollouts are loaded for it.
    rob = robustness_selection(db, Selection(suites=["libero_goal_lan"]), spec, pair=("B0", "M1"))
    with Store(db, read_only=True) as store:
        records = store.records()
    expected = robustness(task_rates(records), registry_perturbations(["libero_goal_lan"]), spec, pair=("B0", "M1"))
    assert to_json(rob) == to_json(expected) and rob.spec == spec
    assert rob.drops["libero_goal_lan"]["B0"][25].drop == 100.0
    # A pair not both in the selection is left out, not an error.
    assert (
        robustness_selection(db, Selection(models=["B0"], suites=["libero_goal_lan"]), spec, ("B0", "M1")).pair is None
    )


def _console() -> tuple[Console, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, color_system=None, width=200), buf


def test_show_summary_writes_each_format(tmp_path):
    summary = summarize(hand_records(), InferenceSpec(resamples=100), pair=("B0", "M1"))
    for fmt in ("json", "csv", "latex", "markdown"):
        console, buf = _console()
        show_summary(console, summary, fmt, tmp_path / f"t.{fmt}")
        assert (tmp_path / f"t.{fmt}").read_text() == render(summary, fmt)
        assert buf.getvalue() == f"wrote {tmp_path / f't.{fmt}'}\n"
    console, buf = _console()
    show_summary(console, summary, "json", None)
    assert json.loads(buf.getvalue())["methods"]["resamples"] == 100
    console, buf = _console()
    show_summary(console, summary, "table", tmp_path / "t.txt")
    assert (tmp_path / "t.txt").read_text() == render_plain(summary)
    with pytest.raises(UserError, match="unknown format 'xml' \\(known: table, json, csv, latex, markdown\\)"):
        show_summary(console, summary, "xml", tmp_path / "t.xml")
    assert not (tmp_path / "t.xml").exists()


def test_show_robustness_and_sequential_refuse_what_they_cannot_write(db, tmp_path):
    rob = robustness_selection(db, Selection(suites=["libero_goal_lan"]), InferenceSpec(resamples=50))
    console, _ = _console()
    with pytest.raises(UserError, match="^robustness writes table, json or latex, not csv$"):
        show_robustness(console, rob, "csv", None)
    show_robustness(console, rob, "json", tmp_path / "rob.json")
    assert json.loads((tmp_path / "rob.json").read_text()) == to_json(rob)
    with pytest.raises(UserError, match="^sequential writes table or json, not latex$"):
        show_sequential(console, None, "latex", None)
    with pytest.raises(UserError, match="fmt=json writes a file$"):
        show_sequential(console, None, "table", tmp_path / "seq.txt")
