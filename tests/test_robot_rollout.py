"""Tiny B0 and M1 deployed by lerobot's own `lerobot-rollout` (sync and RTC) on the plugin's `smva_mock`
robot for a few seconds: the robot's action log, and the RTC arguments SmolVLA's predict_action_chunk saw,
with the weights frozen around it (M1's fused path)."""

import json
import math
import subprocess
import sys

import pytest
from helpers.checkpoints import build_tiny_robot_checkpoint

pytestmark = pytest.mark.slow

HORIZON = 10
# Runs lerobot-rollout's own main() once per argument list in one process (the imports are paid once).
# A spy on SmolVLAPolicy.predict_action_chunk, which SmolMambaPolicy's calls under RTC, writes down what it
# was called with and whether any weight required grad inside the call.
DRIVER = """
import json, sys
from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot.scripts import lerobot_rollout

original = SmolVLAPolicy.predict_action_chunk
calls = None

def spy(self, batch, noise=None, **kw):
    left = kw.get("prev_chunk_left_over")
    calls.write(json.dumps({"delay": kw.get("inference_delay"), "left_over": None if left is None else list(left.shape),
                            "grad": any(p.requires_grad for p in self.parameters())}) + "\\n")
    calls.flush()
    return original(self, batch, noise, **kw)

SmolVLAPolicy.predict_action_chunk = spy
for spy_path, args in json.loads(sys.argv[1]):
    calls = open(spy_path, "w")
    sys.argv = ["lerobot-rollout", *args]
    lerobot_rollout.main()
    calls.close()
"""


def test_lerobot_rollout_drives_b0_and_m1_on_the_mock_robot(plugin_env, tmp_path):
    runs = []
    for mixer in ("attention", "mamba"):
        ckpt = build_tiny_robot_checkpoint(tmp_path / mixer, mixer)
        for inference in ("sync", "rtc"):
            name = f"{mixer}_{inference}"
            args = [
                "--strategy.type=base",
                f"--policy.path={ckpt}",
                "--robot.type=smva_mock",
                f"--robot.action_log={tmp_path / name}.jsonl",
                f"--robot.calibration_dir={tmp_path / 'calibration'}",
                "--robot.step_latency_s=0.01",
                "--task=pick up the cube",
                "--duration=6",
                "--fps=10",
                "--device=cpu",
                "--return_to_initial_position=false",  # the log then holds the policy's actions only
                f"--inference.type={inference}",
            ]
            if inference == "rtc":
                args += [f"--inference.rtc.execution_horizon={HORIZON}", "--inference.queue_threshold=20"]
            runs.append((str(tmp_path / f"{name}.calls.jsonl"), args))
    env = {**plugin_env, "HF_LEROBOT_HOME": str(tmp_path / "hf")}
    r = subprocess.run(
        [sys.executable, "-c", DRIVER, json.dumps(runs)], capture_output=True, text=True, env=env, timeout=600
    )
    assert r.returncode == 0, r.stderr[-3000:]
    for mixer in ("attention", "mamba"):
        for inference in ("sync", "rtc"):
            name = f"{mixer}_{inference}"
            actions = [json.loads(line)["action"] for line in (tmp_path / f"{name}.jsonl").read_text().splitlines()]
            # 6 s at 10 Hz, less the first call's start-up (and a shared CPU's slowness).
            assert len(actions) >= 10, (name, len(actions))
            assert all(len(a) == 6 and all(math.isfinite(v) for v in a.values()) for a in actions), name
            calls = [json.loads(line) for line in (tmp_path / f"{name}.calls.jsonl").read_text().splitlines()]
            if inference == "sync":
                continue  # select_action: SmolVLA's queue of chunks, not predict_action_chunk
            assert len(calls) >= 2, (name, calls)
            assert calls[0]["left_over"] is None and calls[0]["delay"] == 0, (name, calls[0])
            later = calls[1:]
            assert all(c["left_over"] == [HORIZON, 6] for c in later), (name, later)
            assert all(isinstance(c["delay"], int) and c["delay"] >= 1 for c in later), (name, later)
            assert not any(c["grad"] for c in calls), (name, "weights required grad under RTC")
