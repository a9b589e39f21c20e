"""Rollout records for the store and the statistics: a full grid, and a hand-made grid of outcomes that
test_stats works its statistics out from by hand."""

import pytest

from smolmamba_cli.results.records import RolloutRecord


def make_records(
    models=("B0",),
    seeds=(0,),
    suites=("libero_goal",),
    tasks=(0, 1),
    horizons=(1,),
    trials=(0, 1),
    success=lambda *key: True,
) -> list[RolloutRecord]:
    """A full grid of rollout records; `success(model, seed, suite, task, horizon, trial)` decides outcomes."""
    return [
        RolloutRecord(
            model=m,
            seed=s,
            suite=su,
            task_id=t,
            horizon=h,
            trial=k,
            success=bool(success(m, s, su, t, h, k)),
            init_state=k,
        )
        for m in models
        for s in seeds
        for su in suites
        for t in tasks
        for h in horizons
        for k in trials
    ]


@pytest.fixture(scope="module")
def db_of(tmp_path_factory):
    """db_of(records): the path of a fresh SQLite database holding them."""
    from smolmamba_cli.results.store import Store

    def make(records) -> str:
        path = tmp_path_factory.mktemp("db") / "results.db"
        with Store(path) as store:
            store.add_records(records)
        return str(path)

    return make


TRIALS = 4
# Successes out of TRIALS: (model, seed, suite, task_id) -> {horizon: successes}.
HAND_TABLE = {
    ("B0", 0, "libero_spatial", 0): {1: 4, 50: 2},
    ("B0", 0, "libero_spatial", 1): {1: 3, 50: 1},
    ("B0", 0, "libero_goal", 0): {1: 4, 50: 3},
    ("B0", 0, "libero_goal", 1): {1: 2, 50: 0},
    ("B0", 1, "libero_spatial", 0): {1: 3, 50: 2},
    ("B0", 1, "libero_spatial", 1): {1: 3, 50: 2},
    ("B0", 1, "libero_goal", 0): {1: 4, 50: 2},
    ("B0", 1, "libero_goal", 1): {1: 3, 50: 1},
    ("M1", 0, "libero_spatial", 0): {1: 4, 50: 3},
    ("M1", 0, "libero_spatial", 1): {1: 3, 50: 2},
    ("M1", 0, "libero_goal", 0): {1: 4, 50: 4},
    ("M1", 0, "libero_goal", 1): {1: 2, 50: 1},
    ("M1", 1, "libero_spatial", 0): {1: 4, 50: 3},
    ("M1", 1, "libero_spatial", 1): {1: 2, 50: 2},
    ("M1", 1, "libero_goal", 0): {1: 3, 50: 3},
    ("M1", 1, "libero_goal", 1): {1: 3, 50: 2},
}


def hand_records(table=HAND_TABLE, trials=TRIALS) -> list[RolloutRecord]:
    return [
        RolloutRecord(model, seed, suite, task, h, trial, trial < wins)
        for (model, seed, suite, task), by_h in table.items()
        for h, wins in by_h.items()
        for trial in range(trials)
    ]


@pytest.fixture(scope="module")
def hand_db(db_of):
    """The path of a SQLite database holding hand_records()."""
    return db_of(hand_records())


# The top-level keys of a paired summary's --json, in order.
PAIRED_JSON_KEYS = "models horizons suites overall drop paired interaction mcnemar pooled methods".split()
