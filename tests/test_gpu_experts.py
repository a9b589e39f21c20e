"""benchmarks/gpu_experts.py end to end at its smallest on the CPU (`--tiny`): the GPU figures script runs."""

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_experts.py"


def _script():
    spec = importlib.util.spec_from_file_location("gpu_experts", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
def test_tiny_run_prints_figures_and_ratios(tmp_path, capsys):
    out = tmp_path / "figures.json"
    assert (
        _script().main(
            [
                "--tiny",
                "--device",
                "cpu",
                "--steps",
                "1",
                "--warmup",
                "0",
                "--train-batch",
                "2",
                "--infer-batches",
                "1,2",
                "--dtypes",
                "float32",
                "--no-autocast",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "selective scan paths timed for M1: torch (available: torch)" in printed
    assert "ratio to B0:" in printed and "chunk@2 ms" in printed
    results = json.loads(out.read_text())["results"]
    assert [(r["model"], r["scan_path"]) for r in results] == [("B0", "-"), ("M1", "torch")]
    for r in results:
        assert r["train_ms"] > 0 and r["chunk1_ms"] > 0 and r["chunk2_ms"] > 0
    assert "selective scan alone" in printed
    (scan,) = json.loads(out.read_text())["scan"]
    assert scan["scan_path"] == "torch" and scan["scan_infer_ms"] > 0 and scan["scan_train_ms"] > 0


def test_unavailable_scan_path_is_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        _script().main(["--tiny", "--device", "cpu", "--scan-paths", "triton"])
    assert exc.value.code == 2
    assert "scan path 'triton' is not available on cpu (available: torch)" in capsys.readouterr().err
