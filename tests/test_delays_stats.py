"""Success against the inference delay (analysis.delays): cells, the paired difference per cell, the drop over
delays and its interaction, worked out by hand on a small grid."""

import dataclasses

import pytest
from helpers.records import make_records

from smolmamba_cli.analysis.delays import analyse_delays, delay_json, mode_slices
from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.errors import UserError

SPEC = InferenceSpec(resamples=200, seed=0)
TRIALS = (0, 1, 2, 3)
# Successes out of 4 per (model, task, delay) at N=10, naive; sync d=0 is the d=0 of naive.
SUCCESSES = {
    ("B0", 0): {0: 4, 2: 2, 4: 1},
    ("B0", 1): {0: 3, 2: 3, 4: 1},
    ("M1", 0): {0: 4, 2: 4, 4: 3},
    ("M1", 1): {0: 2, 2: 2, 4: 2},
}


def _grid():
    def ok(delay):
        return lambda m, s, su, t, h, k: k < SUCCESSES[(m, t)][delay]

    sync = make_records(models=("B0", "M1"), tasks=(0, 1), horizons=(10,), trials=TRIALS)
    sync = [dataclasses.replace(r, success=ok(0)(r.model, r.seed, r.suite, r.task_id, 10, r.trial)) for r in sync]
    naive = []
    for d in (2, 4):
        rows = make_records(models=("B0", "M1"), tasks=(0, 1), horizons=(10,), trials=TRIALS)
        naive += [
            dataclasses.replace(
                r, delay=d, execution="naive", success=ok(d)(r.model, r.seed, r.suite, r.task_id, 10, r.trial)
            )
            for r in rows
        ]
    return sync + naive


def test_cells_rates_and_counts():
    a = analyse_delays(_grid(), SPEC)
    assert sorted(a.cells) == ["naive", "sync"]
    assert sorted(a.cells["naive"]) == [0, 2, 4]  # d=0 taken from sync
    # B0 at d=2: tasks 2/4 and 3/4 -> (50 + 75) / 2
    assert a.cells["naive"][2]["B0"][10].rate == pytest.approx(62.5)
    assert a.cells["naive"][2]["B0"][10].n == 8
    assert a.cells["sync"][0]["M1"][10].rate == pytest.approx(75.0)


def test_drop_and_interaction_over_delays():
    a = analyse_delays(_grid(), SPEC, pair=("B0", "M1"))
    dd = a.drops["naive"][10]
    assert dd.last == 4
    # B0: (100 - 25 + 75 - 25) / 2 = 62.5; M1: (100 - 75 + 50 - 50) / 2 = 12.5
    assert dd.drop == pytest.approx({"B0": 62.5, "M1": 12.5})
    assert dd.interaction.diff == pytest.approx(12.5 - 62.5)
    assert dd.interaction.ci_low <= dd.interaction.diff <= dd.interaction.ci_high
    assert "sync" not in a.drops  # a delay changes nothing in sync: no drop over delays there
    # paired difference per cell: M1 - B0 at d=4 = (75 + 50)/2 - (25 + 25)/2
    assert a.paired["naive"][4][10].diff == pytest.approx(37.5)


def test_naive_keeps_its_own_d0():
    rows = _grid()
    own = [dataclasses.replace(r, execution="naive", success=False) for r in rows if r.execution == "sync"]
    by_mode = mode_slices(rows + own)
    zero = [r for r in by_mode["naive"] if r.delay == 0]
    assert len(zero) == len(own) and not any(r.success for r in zero)


def test_json_shape():
    js = delay_json(analyse_delays(_grid(), SPEC, pair=("B0", "M1")), SPEC)
    assert js["delay"]["naive"]["2"]["B0"]["10"] == {"rate": 62.5, "n": 8}
    assert js["delay_paired"]["naive"]["4"]["10"]["diff"] == pytest.approx(37.5)
    assert js["delay_drop"]["naive"]["10"]["drop"]["M1"] == pytest.approx(12.5)
    assert js["delay_pair"] == {"baseline": "B0", "candidate": "M1"}
    # The interaction in the horizon interaction's form, and the methods that made it.
    assert {"ci_low", "ci_high", "p", "resamples", "bootstrap", "permutations", "exact", "left_out"} <= set(
        js["delay_drop"]["naive"]["10"]["interaction"]
    )
    assert js["methods"]["resamples"] == 200 and js["methods"]["seed"] == 0


def test_naive_d0_taken_per_cell():
    """A model with its own naive d=0 does not deprive the other of sync's."""
    rows = _grid()
    own = [dataclasses.replace(r, execution="naive") for r in rows if r.execution == "sync" and r.model == "B0"]
    a = analyse_delays(rows + own, SPEC, pair=("B0", "M1"))
    assert a.drops["naive"][10].drop == pytest.approx({"B0": 62.5, "M1": 12.5})
    assert a.drops["naive"][10].interaction is not None


def test_drop_runs_to_the_largest_delay_both_ran():
    extra = [
        dataclasses.replace(r, delay=8) for r in _grid() if r.execution == "naive" and r.delay == 4 and r.model == "B0"
    ]
    a = analyse_delays(_grid() + extra, SPEC, pair=("B0", "M1"))
    assert a.drops["naive"][10].last == 4 and a.drops["naive"][10].interaction is not None
    assert analyse_delays(_grid() + extra, SPEC).drops["naive"][10].last == 8  # without a pair: the largest


def test_errors_are_not_outcomes_and_absent_models_refused():
    rows = [dataclasses.replace(r, error="boom") for r in _grid()]
    with pytest.raises(UserError, match="no rollout outcomes"):
        analyse_delays(rows)
    with pytest.raises(UserError, match="no rollouts of X"):
        analyse_delays(_grid(), pair=("B0", "X"))


def test_tables_hold_every_cell_and_the_drop():
    from smolmamba_cli.report.delays import delay_tables
    from smolmamba_cli.report.tables import plain

    cells, drops = delay_tables(analyse_delays(_grid(), SPEC, pair=("B0", "M1")), SPEC.level)
    text = [[plain(c) for c in row] for section in cells.sections for row in section]
    assert text[0][:5] == ["naive", "2", "N=10", "62.5", "75.0"] and text[0][5].startswith("+12.5 [")
    # naive at d = 0 is sync: its row is sync's, shown once, and the note says so.
    assert [row[:2] for row in text] == [["naive", "2"], ["naive", "4"], ["sync", "0"]]
    assert any("naive at d = 0 is sync" in note for note in cells.notes)
    # Without sync in the table, naive's d = 0 (taken from the sync rollouts) is its own row.
    alone = delay_tables(analyse_delays(_grid(), SPEC, modes=("naive",)), SPEC.level)[0]
    assert [plain(row[1]) for section in alone.sections for row in section] == ["0", "2", "4"]
    drop = [plain(c) for c in drops.sections[0][0]]
    assert drop[:5] == ["naive", "N=10", "0→4", "62.5", "12.5"] and drop[5].startswith("-50.0")


def test_cli_by_delay_and_the_default_slice(db_of):
    import json

    from helpers.cli import smva

    rows = _grid()
    both = db_of(rows)
    sync_only = db_of([r for r in rows if r.execution == "sync"])
    js = smva("stats", "--db", both, "--by-delay", "--paired", "--json", "--resamples", "200")
    assert js.returncode == 0, js.stderr
    out = json.loads(js.stdout)
    assert out["delay_drop"]["naive"]["10"]["drop"] == pytest.approx({"B0": 62.5, "M1": 12.5})
    # Plain stats read sync at d=0 only: the naive rows change nothing.
    plain = [smva("stats", "--db", db, "--paired", "--json", "--resamples", "200") for db in (both, sync_only)]
    assert plain[0].returncode == 0, plain[0].stderr
    assert plain[0].stdout == plain[1].stdout
    naive = smva("stats", "--db", both, "--json", "--execution", "naive", "--delays", "4")
    assert json.loads(naive.stdout)["overall"]["B0"]["10"]["mean"] == pytest.approx(25.0)
    bad = smva("stats", "--db", both, "--execution", "later")
    assert bad.returncode == 2 and bad.stderr.strip().splitlines()[-1].startswith("error: --execution: unknown mode")
    mixed = smva("stats", "--db", both, "--json", "--execution", "naive", "--delays", "2,4")
    assert mixed.returncode == 2 and "--delays: the tables read one slice, got 2, 4" in mixed.stderr
    only_naive = smva("stats", "--db", both, "--by-delay", "--execution", "naive", "--json", "--paired")
    out = json.loads(only_naive.stdout)
    assert list(out["delay"]) == ["naive"] and out["delay_drop"]["naive"]["10"]["last"] == 4
    for flag in ("--by-suite", "--per-task"):
        refused = smva("stats", "--db", both, "--by-delay", "--paired", flag)
        assert refused.returncode == 2 and f"--by-delay has no {flag}" in refused.stderr
    csv = smva("stats", "--db", both, "--by-delay", "--format", "csv")
    assert csv.returncode == 2 and "--by-delay writes table, json, latex, not csv" in csv.stderr


def test_the_report_holds_the_delay_tables_and_their_command(db_of, tmp_path):
    import shlex

    from helpers.cli import smva

    from smolmamba_cli.report import page
    from smolmamba_cli.report.tables import plain

    db = db_of(_grid())
    opts = page.ReportOptions(db=db, spec=InferenceSpec(resamples=200))
    report = page.build(opts, tmp_path / "r")
    (section,) = report.sections
    assert [t.title for t in section.tables] == ["Success rate (%) by inference delay", "Drop over delays (points)"]
    printed = smva(*shlex.split(section.command)[1:])
    assert printed.returncode == 0, printed.stderr
    drop_row = [plain(c) for c in section.tables[1].sections[0][0]]
    assert all(cell.split(" [")[0] in printed.stdout for cell in drop_row)
    _, md = page.write(opts, tmp_path / "w")
    assert "## Inference delay" in md.read_text() or "Inference delay" in md.read_text()
    sync_only = page.build(page.ReportOptions(db=db_of([r for r in _grid() if r.execution == "sync"])), tmp_path / "s")
    assert sync_only.sections == []
