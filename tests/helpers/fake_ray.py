"""A fake sweep that other processes run too: Ray's actors install it with `install` as their worker setup hook
(runtime_env worker_process_setup_hook, with tests/ on PYTHONPATH), a local sweep with monkeypatch.setattr.

The simulator and the loaded policy are faked as in helpers.fake_env.fake_sweep; the policy's actions are its
sampler noise (plus an offset per model), so they follow the common random numbers; an env succeeds when an
action's first coordinate passes a threshold, so outcomes and steps follow the actions. Every process's envs
append their resets and actions to a file of its own under $SMVA_FAKE_DIR, read back with `episodes`.
"""

import json
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from helpers.fake_env import FakeEnv

DIR = "SMVA_FAKE_DIR"  # where the envs write; there a file `hold` stops every step while it exists
OFFSETS = {"B0": 0.0, "M1": 0.5}
THRESHOLD = 1.5


class LoggedEnv(FakeEnv):
    def __init__(self, log: Path):
        super().__init__()
        self.log = log

    def _write(self, **event) -> None:
        with self.log.open("a") as f:
            f.write(json.dumps({"env": id(self), **event}) + "\n")

    def reset_to(self, k, seed=None):
        obs = super().reset_to(k, seed)
        self._write(reset=[k, seed])
        return obs

    def step(self, action):
        while (self.log.parent / "hold").exists():
            time.sleep(0.05)
        obs, _reward, _terminated, truncated, _info = super().step(action)
        self._write(action=[float(a) for a in action])
        done = bool(action[0] > THRESHOLD)
        return obs, float(done), done, truncated, {"is_success": done}


class LoggedPool:
    """Stands in for EnvPool: fresh LoggedEnvs for each request."""

    def get(self, task, camera_size, n):
        return [LoggedEnv(Path(os.environ[DIR]) / f"{os.getpid()}.jsonl") for _ in range(n)]

    def close(self):
        pass


class NoisePolicy:
    """Stands in for a loaded checkpoint: each env's actions are its sampler noise plus the model's offset."""

    chunk_size, noise_shape = 4, (4, 7)

    def __init__(self, label):
        self.offset = OFFSETS[label]

    def __call__(self, batch, noise):
        return noise[:, :, :7].numpy().astype(np.float32) + self.offset


def install(setattr=setattr) -> None:
    """Fake the simulator and the loaded policy in this process (setattr: monkeypatch.setattr in a test)."""
    from smolmamba_cli.evaluation import rollout, sweep

    setattr(rollout, "policy_inputs", lambda obs, language: list(obs))
    setattr(sweep._Runner, "policy", lambda self, i: NoisePolicy(self.runs.checkpoints[i].label))
    setattr(sweep, "EnvPool", LoggedPool)


def episodes(root: Path) -> Counter:
    """(init state, scene seed, actions) of every episode the envs under `root` ran, counted."""
    out, current = Counter(), {}
    for path in sorted(root.glob("*.jsonl")):
        for line in path.read_text().splitlines():
            event = json.loads(line)
            key = (path.name, event["env"])
            if "reset" in event:
                if key in current:
                    out[current[key][0], tuple(current[key][1])] += 1
                current[key] = (tuple(event["reset"]), [])
            else:
                current[key][1].append(tuple(event["action"]))
    for reset, actions in current.values():
        out[reset, tuple(actions)] += 1
    return out
