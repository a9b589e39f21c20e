"""The sweep's live view shows its throughput: rollouts an hour since it started, and the policy's mean batch
size over the rollouts that recorded one (issue 24)."""

import dataclasses
import types

from smolmamba_cli.commands import eval as eval_cmd
from smolmamba_cli.evaluation.sweep import SweepSummary
from smolmamba_cli.results.records import RolloutRecord


def test_the_progress_shows_rollouts_an_hour(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(eval_cmd, "time", types.SimpleNamespace(monotonic=lambda: now[0]))
    record = RolloutRecord("B0", 0, "libero_goal", 0, 1, 0, True)
    with eval_cmd.SweepDisplay() as display:
        display.start(SweepSummary(total=10), [])
        (task,) = display.progress.tasks
        assert task.fields["rate"] == ""
        now[0] += 1.8
        display.rollout(record, True)
        assert task.fields["rate"] == "2,000 rollouts/h" and task.completed == 1
        now[0] += 1.8
        display.rollout(record, True)
        assert task.fields["rate"] == "2,000 rollouts/h" and task.completed == 2
        now[0] += 3.6
        display.rollout(record, True)
        assert task.fields["rate"] == "1,500 rollouts/h"


def test_the_progress_shows_the_mean_policy_batch_once_a_rollout_recorded_one():
    record = RolloutRecord("B0", 0, "libero_goal", 0, 1, 0, True)
    with eval_cmd.SweepDisplay() as display:
        display.start(SweepSummary(total=10), [])
        (task,) = display.progress.tasks
        display.rollout(record, True)  # no batch recorded (as before the policy server): nothing shown
        assert task.fields["batch"] == ""
        display.rollout(dataclasses.replace(record, trial=1, policy_batch=6.0), True)
        assert task.fields["batch"] == "batch 6.0"
        display.rollout(dataclasses.replace(record, trial=2, policy_batch=8.8), True)
        display.rollout(dataclasses.replace(record, trial=3), True)  # skipped, not counted as 0
        assert task.fields["batch"] == "batch 7.4"
        line = display.progress.columns[-1].render(task)
        assert str(line) == "batch 7.4"
