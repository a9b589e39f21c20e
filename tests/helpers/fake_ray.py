"""A fake sweep that other processes run too: Ray's actors install it with `install` as their worker setup hook
(runtime_env worker_process_setup_hook, with tests/ on PYTHONPATH), a local sweep with monkeypatch.setattr.

The simulator and the loaded policy are faked as in helpers.fake_env.fake_sweep; the policy's actions are its
sampler noise (plus an offset per model), so they follow the common random numbers; an env succeeds when an
action's first coordinate passes a threshold, so outcomes and steps follow the actions. Every process's envs
append their resets and actions to a file of its own under $SMVA_FAKE_DIR, read back with `episodes`. While a
file `tiny` is there, the policies are the real checkpoints (the tiny B0 and M1) on inputs drawn from each
env's trial, so that a batched forward (--batching fast) really runs.

`FakeRay` stands in for the ray module itself, in the driver's process, for what a real cluster cannot be made
to do on cue: a batch that never ends, a Ctrl-C while another batch has ended.
"""

import json
import os
import time
from collections import Counter
from pathlib import Path

import numpy as np

from helpers.fake_env import FakeEnv, tiny_policy_inputs

DIR = "SMVA_FAKE_DIR"  # where the envs write; there a file `hold` stops every step while it exists
OFFSETS = {"B0": 0.0, "M1": 0.5}
THRESHOLD = 1.5
TINY_THRESHOLD = 0.5  # the tiny checkpoints' actions pass this at some steps, not all (tests/test_batching.py's)


def tiny() -> bool:
    """Whether the policies are the real tiny checkpoints now (a file `tiny` under $SMVA_FAKE_DIR): every
    process sees the same answer, the actors Ray started before included."""
    return (Path(os.environ[DIR]) / "tiny").exists()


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
        done = bool(action[0] > (TINY_THRESHOLD if tiny() else THRESHOLD))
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


def tiny_inputs(observations, language) -> dict:
    """The tiny checkpoints' inputs, each env's drawn from its trial alone (a row never depends on its batch)."""
    import torch

    rows = [tiny_policy_inputs(1, language, seed=obs["trial"]) for obs in observations]
    return {k: torch.cat([row[k] for row in rows]) for k in rows[0] if k != "task"} | {"task": [language] * len(rows)}


def install(setattr=setattr) -> None:
    """Fake the simulator and the loaded policy in this process (setattr: monkeypatch.setattr in a test)."""
    from smolmamba_cli.evaluation import rollout, sweep

    load = sweep._Runner.policy

    def policy(self, i):
        return load(self, i) if tiny() else NoisePolicy(self.runs.checkpoints[i].label)

    setattr(rollout, "policy_inputs", lambda obs, language: tiny_inputs(obs, language) if tiny() else list(obs))
    setattr(sweep._Runner, "policy", policy)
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


class WouldHang(BaseException):  # noqa: N818 - not an error of the code under test: what real Ray would do
    """Real Ray would wait here forever: a result asked for with no timeout, of a call that never ends."""


class FakeRay:
    """The ray module as RayEngine uses it, in this process: an actor is an object here, a call runs when it
    is made and its result is ready at once, except the first call `stuck(job)` is true of, which never ends,
    nor does any call to its actor after it. The `interrupt_at`-th ray.wait (1-based) gets a KeyboardInterrupt,
    as a Ctrl-C in the driver there. Waiting with no timeout for what never ends raises WouldHang."""

    def __init__(self, cpus=2, stuck=lambda job: False, interrupt_at=None):
        import ray

        self.exceptions = ray.exceptions
        self.cpus, self.stuck, self.interrupt_at = cpus, stuck, interrupt_at
        self.waits, self.started, self.killed = 0, [], []

    def cluster_resources(self) -> dict:
        return {"CPU": float(self.cpus)}

    def remote(self, **options):
        return lambda cls: _ActorClass(self, cls)

    def wait(self, refs, *, num_returns=1, timeout=None):
        self.waits += 1
        if self.waits == self.interrupt_at:
            raise KeyboardInterrupt
        ready = [ref for ref in refs if ref.ready][:num_returns]
        if len(ready) < num_returns and timeout is None:
            raise WouldHang(f"ray.wait for {num_returns} of {len(refs)} with {len(ready)} ever ready, no timeout")
        return ready, [ref for ref in refs if ref not in ready]

    def get(self, ref, *, timeout=None):
        if not ref.ready:
            raise WouldHang("ray.get of a call that never ends, no timeout")
        if isinstance(ref.value, BaseException):
            raise ref.value
        return ref.value

    def kill(self, actor) -> None:
        actor.dead = True
        self.killed.append(actor.name)


class _Ref:
    def __init__(self, ready, value=None):
        self.ready, self.value = ready, value


class _ActorClass:
    def __init__(self, ray, cls, name=None):
        self.ray, self.cls, self.name = ray, cls, name

    def options(self, name):
        return _ActorClass(self.ray, self.cls, name)

    def remote(self, *args):
        actor = _Actor(self.ray, self.name, self.cls(*args))
        self.ray.started.append(self.name)
        return actor


class _Actor:
    def __init__(self, ray, name, obj):
        self.ray, self.name, self.obj, self.dead, self.stuck = ray, name, obj, False, False

    def __getattr__(self, method):
        actor = self

        class Method:
            @staticmethod
            def remote(*args):
                if actor.dead:
                    return _Ref(True, actor.ray.exceptions.RayActorError())
                actor.stuck = actor.stuck or (method == "run" and actor.ray.stuck(*args))
                return _Ref(False) if actor.stuck else _Ref(True, getattr(actor.obj, method)(*args))

        return Method
