"""Meta-World MT50 rows in `smva stats`: tabled by difficulty (easy, medium, hard, very hard), as SmolVLA
reports them, the overall row over all 50; and `smva import csv` takes Meta-World suites."""

import sys

import pytest
from helpers.records import db_of, make_records  # noqa: F401 - the fixture

from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.errors import UserError
from smolmamba_cli.metaworld.suites import DIFFICULTIES, MT50, difficulty, task_names
from smolmamba_cli.results.csvio import import_csv
from smolmamba_cli.results.store import Store

NAMES = task_names(MT50)
# B0 succeeds on every easy task, M1 on every easy and medium one; both fail the rest.
WINS = {"B0": {"easy"}, "M1": {"easy", "medium"}}


def mt50_records():
    return make_records(
        models=("B0", "M1"),
        suites=(MT50,),
        tasks=range(50),
        horizons=(1, 50),
        success=lambda m, s, su, t, h, k: difficulty(NAMES[t]) in WINS[m],
    )


def test_mt50_is_tabled_by_difficulty():
    summary = summarize(mt50_records(), pair=("B0", "M1"))
    assert list(summary.suites) == [f"metaworld_{d}" for d in DIFFICULTIES]
    for d in DIFFICULTIES:
        for model, wins in WINS.items():
            assert summary.suites[f"metaworld_{d}"][model][1].mean == (100.0 if d in wins else 0.0)
    # The overall row is MT50's average over its 50 tasks: 28 easy, 11 medium.
    assert summary.overall["B0"][1].mean == pytest.approx(100 * 28 / 50)
    assert summary.overall["M1"][50].mean == pytest.approx(100 * 39 / 50)
    # A task keeps its identity: MT50's task 28 is medium's first, door-lock (McNemar pairs it so).
    first_medium = {r.task_id for r in summary.rates if r.suite == "metaworld_medium" and r.task_id == 0}
    assert first_medium == {0} and NAMES[28] == task_names("metaworld_medium")[0]
    assert summary.mcnemar[1].b == 0 and summary.mcnemar[1].c == 2 * 11  # 11 medium tasks x 2 trials


def test_smva_stats_shows_the_difficulties(db_of, monkeypatch, capsys):  # noqa: F811
    from smolmamba_cli.cli import main

    monkeypatch.setattr(
        sys, "argv", ["smva", "stats", "--db", db_of(mt50_records()), "--suites", MT50, "--format", "csv"]
    )
    try:
        main()
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert all(f"metaworld_{d}" in out for d in DIFFICULTIES) and MT50 not in out


def test_import_csv_routes_metaworld_suites(tmp_path):
    header = "model,seed,suite,task_id,horizon,trial,success\n"
    good = tmp_path / "good.csv"
    good.write_text(header + "B0,0,metaworld_mt50,49,1,0,1\nB0,0,metaworld_very_hard,4,1,0,0\n")
    with Store(tmp_path / "r.db") as store:
        assert import_csv(store, good) == 2
    bad = tmp_path / "bad.csv"
    bad.write_text(header + "B0,0,metaworld_mt50,50,1,0,1\nB0,0,metaworld_nope,0,1,0,1\n")
    with Store(tmp_path / "s.db") as store, pytest.raises(UserError) as exc:
        import_csv(store, bad)
    assert "metaworld_mt50 has tasks 0-49; no task 50" in str(exc.value) and "unknown suite 'metaworld_nope'" in str(
        exc.value
    )
