"""smolmamba_cli.results.records: one task and one rollout record for the whole pipeline."""

from __future__ import annotations

import pickle

from smolmamba_cli.libero.suites import Task
from smolmamba_cli.results.records import ROLLOUT_COLUMNS, TRIAL_KEY, RolloutRecord


def test_a_task_is_its_key():
    task = Task("libero_goal", 3, "open_the_drawer", "open the drawer")
    assert task == ("libero_goal", 3) and {("libero_goal", 3): "x"}[task] == "x"
    suite, task_id = task
    assert (suite, task_id, task.suite, task.task_id) == ("libero_goal", 3, "libero_goal", 3)
    assert sorted([Task("libero_object", 0), task, ("libero_goal", 1)]) == [
        ("libero_goal", 1),
        task,
        ("libero_object", 0),
    ]
    again = pickle.loads(pickle.dumps(task))  # as a sweep hands it to a worker process
    assert (again, again.name, again.language) == (task, "open_the_drawer", "open the drawer")


def test_record_keys_and_columns():
    r = RolloutRecord("M1", 2, "libero_10", 4, 25, 7, True, task_name="put the pot on the stove")
    assert r.key == ("M1", 2, "libero_10", 4, 25, 0, "sync", 7) and r.key[2:] == tuple(getattr(r, k) for k in TRIAL_KEY)
    assert r.task == ("libero_10", 4) and r.task.name == "put the pot on the stove"
    assert "model" not in ROLLOUT_COLUMNS and set(TRIAL_KEY) <= set(ROLLOUT_COLUMNS)
