"""Meta-World tasks in lerobot's own `MetaworldEnv`, with observations mapped onto the policies' inputs.

The env is lerobot 0.6.1's, as lerobot-eval builds it (`obs_type="pixels_agent_pos"`, camera `corner2`,
which lerobot moves and flips upright; the MT1 task set of seed 42, objects placed from the reset's seed).
lerobot ignores `observation_width/height`: what is rendered is Meta-World's default, RENDERED_SIZE.

Policies see Meta-World as lerobot-eval shows it and as its datasets (`lerobot/metaworld_mt50`, and what
`smva record` writes) name it: lerobot's `preprocess_observation` makes `observation.image` (the one
camera) and `observation.state` (`agent_pos`: hand xyz, gripper opening), then lerobot's Meta-World env
processor (identity) runs; the env takes 4 action values (hand xyz delta, gripper). A policy for it is
trained on such a dataset (its own features, data.datasets), not LIBERO's 2 cameras and 8-dim state.
"""

from __future__ import annotations

import contextlib
import functools
import os
import threading

import numpy as np

from ..libero.suites import Task
from .suites import task_names

os.environ.setdefault("MUJOCO_GL", "egl")  # before the first MuJoCo import, as for LIBERO
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

CAMERA = "corner2"
RENDERED_SIZE = (480, 480)  # Meta-World's default render, whatever lerobot's env is told

_RENDERS = threading.local()  # .skip: this thread's env steps return blank images


@functools.cache
def _env_class():
    # Defined on first use: importing lerobot's Meta-World env loads MuJoCo and every task's class.
    from lerobot.envs.metaworld import MetaworldEnv

    class TaskEnv(MetaworldEnv):
        """One Meta-World task; `reset_to(k, seed)` starts trial k with the objects placed from `seed`."""

        def __init__(self, task: Task):
            super().__init__(task=task_names(task.suite)[task.task_id], camera_name=CAMERA, obs_type="pixels_agent_pos")
            self.spec_task = task
            self._blank = None

        def reset_to(self, k: int, seed: int | None = None) -> dict:
            # Meta-World has no init states: trial k differs from trial j by its seed alone (the sweep's
            # scene seed), so a trial needs no table.
            observation = self.reset(seed=seed)[0]
            self._blank = np.zeros_like(observation["pixels"])
            return observation

        def step(self, action: np.ndarray):
            if not getattr(_RENDERS, "skip", False) or self._blank is None:
                return super().step(action)
            # Rendering only reads the simulation: a step whose image nothing reads skips it (160 ms of 166).
            self._env.render = lambda: self._blank
            try:
                return super().step(action)
            finally:
                del self._env.render

    return TaskEnv


def fps() -> int:
    """The control rate lerobot's env declares (its render_fps): the rate of a dataset recorded from it."""
    return _env_class().metadata["render_fps"]


def make_env(task: Task, camera_size: tuple[int, int] | None = None):
    """A lazily built env for the task (the simulator starts on the first reset). `camera_size` is the
    policy's and is not used: lerobot renders RENDERED_SIZE, and SmolVLA resizes what it gets."""
    return _env_class()(task)


@contextlib.contextmanager
def camera_renders(on: bool):
    """Within it, this thread's env steps render the camera (on) or return a blank image (off); physics and
    success are the same either way."""
    before = getattr(_RENDERS, "skip", False)
    _RENDERS.skip = not on
    try:
        yield
    finally:
        _RENDERS.skip = before


@functools.cache
def _env_processor():
    from lerobot.envs.configs import MetaworldEnv as MetaworldEnvConfig

    return MetaworldEnvConfig().get_env_processors()[0]


def policy_inputs(observations: list[dict], language: str) -> dict:
    """Raw env observations -> the batch a policy's preprocessor takes (see the module docstring)."""
    from lerobot.envs.utils import preprocess_observation

    from ..libero.env import stack

    batch = preprocess_observation(stack(observations))
    batch["task"] = [language] * len(observations)
    return _env_processor()(batch)


def view_frame(observation: dict) -> np.ndarray:
    """The camera image as lerobot returns it (already upright)."""
    return observation["pixels"]
