"""benchmarks/gpu_rollouts.py's GPU busy fraction and its policy server's timing, without a GPU or a simulator
(the script's own `--tiny` run is its end-to-end smoke check: minutes of LIBERO on this box)."""

import importlib.util
import time
from pathlib import Path

import numpy as np
import pytest
import torch

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_rollouts.py"


@pytest.fixture(scope="module")
def script():
    spec = importlib.util.spec_from_file_location("gpu_rollouts", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_sampler_means_what_it_read(script):
    values = iter([0.2, 0.4, 0.6] + [0.6] * 1000)
    with script.Sampler(lambda: next(values), period=0.01) as sampler:
        while len(sampler.samples) < 3:
            time.sleep(0.01)
    read = sampler.samples
    assert read[:3] == [0.2, 0.4, 0.6]
    assert sampler.mean == pytest.approx(sum(read) / len(read))
    assert script.Sampler(lambda: 1.0).mean is None  # never started: no sample, no figure


def test_busy_fraction_names_its_source(script):
    with script.Busy("cuda", lambda: 0.5) as busy:
        while not busy.sampler.samples:
            time.sleep(0.01)
    assert (busy.source, busy.fraction(1.0, 4.0)) == (script.NVML, 0.5)
    synced = script.Busy("cuda", None)  # no NVML: the share of the wall time in the synchronized policy calls
    assert (synced.source, synced.fraction(1.0, 4.0)) == (script.SYNCED, 0.25)
    cpu = script.Busy("cpu", lambda: 0.5)
    assert (cpu.source, cpu.fraction(1.0, 4.0)) == (script.NO_GPU, None)
    assert script.busy_text({"gpu_busy": None, "gpu_busy_source": cpu.source}) == "GPU busy n/a (CPU)"
    assert script.busy_text({"gpu_busy": 0.25, "gpu_busy_source": synced.source}) == (
        "GPU busy 25% (policy calls, synchronized)"
    )
    assert script.nvml_reader("cpu") is None


class _SlowPolicy:
    """A ChunkPolicy stand-in whose call takes `seconds`: zeros for each row."""

    batching = "fast"

    def __init__(self, seconds: float):
        self.seconds = seconds

    def __call__(self, batch, noise):
        time.sleep(self.seconds)
        return np.zeros((len(noise), 2, 1), dtype=np.float32)


def test_timed_server_adds_up_its_calls_seconds(script):
    from smolmamba_cli.evaluation.policy_server import Request

    server = script.TimedServer(lambda _checkpoint: _SlowPolicy(0.05), max_rows=4, max_wait=0.0, clients=2)
    batch = {"observation.state": torch.zeros(1, 8), "task": ["t"]}
    # Two clients' requests gathered into one call, then one alone, then the end: as served to the env workers.
    queued = iter([("a", Request(0, "chunk", batch, torch.zeros(1, 2, 1))) for _ in range(3)] + [None])
    replies = []
    server.serve(lambda timeout: next(queued), lambda tag, reply: replies.append((tag, reply.rows)))
    assert replies == [("a", 2), ("a", 2), ("a", 1)]
    assert (server.batches, server.rows) == (2, 3)
    assert 0.1 <= server.seconds < 0.5
