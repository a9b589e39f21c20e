"""`smva quickstart` end to end at its smallest: tiny training, real LIBERO rollouts, tables."""

import subprocess
import sys

import pytest

from smolmamba_cli.results.store import Store

MAX_LINES = 100  # of stdout and stderr together; the tables (stats, probe) and the real experiment's commands are most


@pytest.mark.sim
@pytest.mark.slow
def test_quickstart_trains_sweeps_and_reports(tmp_path, tiny_root):
    db, out = tmp_path / "r.db", tmp_path / "qs"
    args = [
        sys.executable,
        "-m",
        "smolmamba_cli",
        "quickstart",
        "--db",
        str(db),
        "--output",
        str(out),
        "--steps",
        "2",
        "--tasks",
        "0",
        "--horizons",
        "1,3",
        "--trials",
        "1",
        "--max-steps",
        "3",
    ]
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "mean nothing" in r.stdout and "smva sweep --checkpoints" in r.stdout
    assert "Mean success rate" in r.stdout and "M1-tiny" in r.stdout
    # The terminal shows progress and results; the libraries' chatter (video encoder, warnings) is in the log.
    shown = (r.stdout + r.stderr).splitlines()
    assert len(shown) < MAX_LINES, "\n".join(shown)
    assert not [line for line in shown if "Svt[" in line or "warning" in line.lower()], "\n".join(shown)
    assert f"goes to {out / 'quickstart.log'}" in r.stdout and (out / "quickstart.log").stat().st_size > 0
    # The probe ran on the tiny dataset's frames (2 per episode, 2 episodes) and the report was written.
    assert "Chunk error by position in the predicted chunk" in r.stdout and "B0-tiny seed 0: 4 frames" in r.stdout
    report = out / "report" / "report.html"
    assert f"report: {report}" in r.stdout and report.is_file() and (out / "report" / "report.md").is_file()
    page = report.read_text()
    assert "Mean success rate (%) over 1 suite, 1 task" in page and "M1-tiny−B0-tiny" in page
    assert page.count("<img ") == 6  # success x2, per task, loss, probe, the compute frontier

    store = Store(db)
    assert {(p.model, p.split) for p in store.probe_rows()} == {("B0-tiny", "all"), ("M1-tiny", "all")}
    runs = {(run.label, run.mixer, run.status) for run in store.runs()}
    assert runs == {("B0-tiny", "attention", "done"), ("M1-tiny", "mamba", "done")}
    everything = store.records()
    recs = [r for r in everything if r.execution == "sync"]
    # The delay grid: d = 0 and 2 at N=25, naive and rtc, one trial of the one task.
    assert sorted((r.model, r.horizon, r.delay, r.execution) for r in everything if r.execution != "sync") == [
        (m, 25, d, e) for m in ("B0-tiny", "M1-tiny") for d in (0, 2) for e in ("naive", "rtc")
    ]
    assert "Success rate (%) by inference delay" in page
    assert sorted((r.model, r.suite, r.task_id, r.horizon, r.trial) for r in recs) == [
        (m, "libero_object", 0, n, 0) for m in ("B0-tiny", "M1-tiny") for n in (1, 3)
    ]
    assert all(r.error is None and r.steps <= 3 for r in recs)
    assert {(r.horizon, r.policy_calls) for r in recs if r.steps == 3} <= {(1, 3), (3, 1)}

    # A rerun reuses the checkpoints and finds every rollout stored.
    r = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout.count("reusing") == 2 and "training B0-tiny" not in r.stdout
    assert len(Store(db).records()) == 4 + 8


def test_mixers_are_labelled_as_runs_and_paired_b0_first():
    from smolmamba_cli.quickstart import models, pair

    assert models(["attention", "mamba"]) == {"B0-tiny": "attention", "M1-tiny": "mamba"}  # the default
    assert models(["mlp", "B0", "gru"]) == {"MLP-tiny": "mlp", "B0-tiny": "attention", "GRU-tiny": "gru"}
    assert pair(["MLP-tiny", "B0-tiny", "M1-tiny"]) == ("B0-tiny", "M1-tiny")
    assert pair(["MLP-tiny", "B0-tiny", "GRU-tiny"]) == ("B0-tiny", "MLP-tiny")
    assert pair(["GRU-tiny", "MLP-tiny"]) == ("GRU-tiny", "MLP-tiny")


@pytest.mark.parametrize(
    "mixers, message",
    [
        (["attention", "foo"], "unknown mixer 'foo' (choose attention/B0, mamba/M1, mamba2/M2, gated-deltanet/GDN, "),
        (["mlp", "MLP"], "mixers names mlp twice"),
        (["mlp"], "mixers needs at least two mixers (a baseline and a candidate), got 1"),
    ],
)
def test_bad_mixers_are_one_line(mixers, message):
    from smolmamba_cli.errors import UserError
    from smolmamba_cli.policies.smolmamba.mixers import MIXERS
    from smolmamba_cli.quickstart import models

    with pytest.raises(UserError) as refused:
        models(mixers)
    assert str(refused.value).startswith(message) and "\n" not in str(refused.value)
    if "unknown" in message:
        assert all(name in str(refused.value) for name in MIXERS)


def test_an_unknown_mixer_stops_the_command_before_it_writes(tmp_path):
    from helpers.cli import smva

    r = smva(
        "quickstart", "--mixers", "attention,foo", "--output", str(tmp_path / "qs"), "--db", str(tmp_path / "r.db")
    )
    assert r.returncode == 2 and r.stderr.startswith("error: unknown mixer 'foo' (choose attention/B0, ")
    assert r.stderr.count("\n") == 1 and not (tmp_path / "qs").exists() and not (tmp_path / "r.db").exists()


@pytest.mark.sim
@pytest.mark.slow
def test_quickstart_runs_any_set_of_mixers(tmp_path, tiny_root):
    db, out = tmp_path / "r.db", tmp_path / "qs"
    args = ["--db", str(db), "--output", str(out), "--steps", "2", "--tasks", "0", "--horizons", "1,3"]
    args += ["--trials", "1", "--max-steps", "3", "--mixers", "attention,mlp", "--delays", "none"]  # no delay grid
    r = subprocess.run([sys.executable, "-m", "smolmamba_cli", "quickstart", *args], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "training MLP-tiny (mlp mixer)" in r.stdout and "M1-tiny" not in r.stdout
    store = Store(db)
    assert {(run.label, run.mixer, run.status) for run in store.runs()} == {
        ("B0-tiny", "attention", "done"),
        ("MLP-tiny", "mlp", "done"),
    }
    assert sorted((r.model, r.horizon) for r in store.records()) == [
        (m, n) for m in ("B0-tiny", "MLP-tiny") for n in (1, 3)
    ]
    assert {p.model for p in store.probe_rows()} == {"B0-tiny", "MLP-tiny"}
    assert "MLP-tiny−B0-tiny" in (out / "report" / "report.html").read_text()  # the pair: B0 and the other
