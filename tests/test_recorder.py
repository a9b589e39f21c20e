"""The training recorder (run row, JSONL log, tracking) and the command's progress display keep I/O and
drawing out of the training step: records are written together, at most once a second and before a
checkpoint is recorded; the display redraws at most once a second, from the loop, with no thread."""

import threading

from smolmamba_cli.commands.train import TrainDisplay
from smolmamba_cli.results.store import Store
from smolmamba_cli.training import recorder as recorders
from smolmamba_cli.training.log import read_log
from smolmamba_cli.training.recorder import Recorder
from smolmamba_cli.training.tracking import TrackingOptions

ROW = {"label": "B0", "seed": 0, "mixer": "attention", "precision": "lerobot"}


def _record(step: int) -> dict:
    return {"step": step, "loss": 1.0 / step, "lr": 1e-4, "grad_norm": 2.0, "samples_per_s": 50.0, "elapsed_s": 0.1}


def _open(tmp_path, store, start_step=0):
    return Recorder.open(
        store,
        output=tmp_path,
        start_step=start_step,
        row=ROW,
        tracking_opts=TrackingOptions(),
        tracking_config={},
    )


def test_steps_are_written_together_and_before_the_checkpoint_is_recorded(tmp_path, monkeypatch):
    clock = [100.0]
    monkeypatch.setattr(recorders.time, "monotonic", lambda: clock[0])
    with Store(tmp_path / "r.db") as store:
        rec = _open(tmp_path, store)
        assert store.find_run("B0", 0).status == "running"
        for step in (1, 2, 3):
            rec.step(_record(step))
        assert not rec.log.path.exists()  # within the second: nothing written yet
        clock[0] += 1.0
        rec.step(_record(4))
        assert [r["step"] for r in read_log(rec.log.path)] == [1, 2, 3, 4]  # a second on: all at once
        rec.step(_record(5))
        rec.saved(5, tmp_path / "checkpoints" / "000005" / "pretrained_model")
        assert [r["step"] for r in read_log(rec.log.path)] == [1, 2, 3, 4, 5]
        run = store.find_run("B0", 0)
        assert (run.steps, run.checkpoint) == (5, str(tmp_path / "checkpoints" / "000005" / "pretrained_model"))
        rec.step(_record(6))
        rec.finished("failed")  # a failure flushes its steps; the row keeps the last checkpoint's step
        assert read_log(rec.log.path)[-1] == _record(6)
        run = store.find_run("B0", 0)
        assert (run.status, run.steps) == ("failed", 5)


def test_a_resumed_run_keeps_the_log_up_to_its_checkpoint(tmp_path):
    with Store(tmp_path / "r.db") as store:
        rec = _open(tmp_path, store)
        for step in range(1, 8):
            rec.step(_record(step))
        rec.finished("interrupted", 7)
        resumed = _open(tmp_path, store, start_step=5)
        assert resumed.last == _record(5) and [r["step"] for r in read_log(resumed.log.path)] == [1, 2, 3, 4, 5]
        assert store.find_run("B0", 0).status == "running"


def test_the_display_redraws_at_most_once_a_second_without_a_thread():
    display = TrainDisplay()
    threads = threading.active_count()
    with display:
        display.start({"label": "B0", "seed": 0, "steps": 200}, 0)
        assert threading.active_count() == threads  # no refresh thread of rich's
        draws = []
        display.progress.refresh = lambda: draws.append(display.progress.tasks[0].completed)
        for step in range(1, 201):  # 200 steps within well under a second
            display.step(_record(step))
        assert draws == [1, 200]  # the first step, then the last
        assert display.progress.tasks[0].fields["sps"] == 50.0
