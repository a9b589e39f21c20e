"""Settle a LIBERO scene the way an evaluation starts it, without rendering, and read every object's pose.

The protocol is lerobot's (`LiberoEnv.reset`): a hard reset, `set_init_state(states[k])`, then 10 no-op
steps with [0,0,0,0,0,0,-1]. Cameras are off: rendering does not touch the physics, and without it
the 10 steps cost about 0.3 s instead of about 4 s. LIBERO places its fixtures (cabinets, stoves; not
part of the init state) from NumPy's global generator on every reset, so the generator is seeded
from the scene first: an init state then means one scene.
"""

from __future__ import annotations

import dataclasses
import hashlib
import os

import numpy as np

from ..libero.env import SETTLE_STEPS, init_states
from ..libero.suites import Task

SETTLE_ACTION = (0, 0, 0, 0, 0, 0, -1)  # lerobot's get_libero_dummy_action(): arm still, gripper open


def scene_seed(task: Task, init_state: int) -> int:
    """A fixed seed for the fixture placement of one (suite, task, init state)."""
    key = f"{task.suite}/{task.task_id}/{init_state}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:4], "little")


@dataclasses.dataclass(frozen=True)
class Pose:
    pos: tuple[float, float, float]  # metres, world frame
    quat: tuple[float, float, float, float]  # w, x, y, z (MuJoCo's order)


class PhysicsEnv:
    """One LIBERO task with its offscreen renderer and camera observations off, kept open across resets."""

    def __init__(self, task: Task):
        from libero.libero import get_libero_path
        from libero.libero.envs.env_wrapper import ControlEnv

        bench_task = _task_record(task)
        bddl = os.path.join(get_libero_path("bddl_files"), bench_task.problem_folder, bench_task.bddl_file)
        # Same arguments as lerobot's OffScreenRenderEnv, minus the renderer.
        self._env = ControlEnv(
            bddl_file_name=bddl, control_freq=20, hard_reset=True, has_offscreen_renderer=False, use_camera_obs=False
        )
        self._states = init_states(task)
        self.task = task

    @property
    def n_init_states(self) -> int:
        return len(self._states)

    def settle(self, k: int) -> dict[str, Pose]:
        """Poses of every free-floating body after the reset to init state k and the settle steps."""
        self._env.seed(scene_seed(self.task, k))
        self._env.reset()
        self._env.set_init_state(self._states[k])
        for _ in range(SETTLE_STEPS):
            self._env.step(list(SETTLE_ACTION))
        return movable_poses(self._env.sim)

    def close(self) -> None:
        self._env.close()


def _task_record(task: Task):
    from ..libero.suites import load_benchmark

    return load_benchmark(task.suite).get_task(task.task_id)


def movable_poses(sim) -> dict[str, Pose]:
    """Every body on a free joint (LIBERO's movable objects; the robot is mounted), by body name."""
    import mujoco

    model, data = sim.model._model, sim.data._data
    poses = {}
    for j in range(model.njnt):
        if model.jnt_type[j] != mujoco.mjtJoint.mjJNT_FREE:
            continue
        b = model.jnt_bodyid[j]
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b)
        poses[name] = Pose(tuple(float(v) for v in data.xpos[b]), tuple(float(v) for v in data.xquat[b]))
    return poses


# MuJoCo's xquat is normalised, and the reference table rounds it to 1e-6: a norm this far from 1 is no rotation.
QUAT_NORM_TOL = 1e-3


def pose_problem(p: Pose) -> str:
    """Why a pose cannot be compared ('' if it can): a NaN or infinite value, or a quaternion that is not a
    rotation (a zero one, say), for which the distances below mean nothing."""
    if not np.isfinite([*p.pos, *p.quat]).all():
        return "not finite"
    norm = float(np.linalg.norm(p.quat))
    return "" if abs(norm - 1.0) <= QUAT_NORM_TOL else f"quaternion of norm {norm:.3g}"


def position_mm(a: Pose, b: Pose) -> float:
    return 1000.0 * float(np.linalg.norm(np.subtract(a.pos, b.pos)))


def angle_deg(a: Pose, b: Pose) -> float:
    """The rotation between two unit quaternions, in degrees (q and -q are the same rotation); NaN when
    either is not finite (np.clip keeps a NaN, where min(1.0, nan) would read it as 0 degrees)."""
    dot = abs(float(np.dot(a.quat, b.quat))) / (np.linalg.norm(a.quat) * np.linalg.norm(b.quat))
    return float(np.degrees(2.0 * np.arccos(np.clip(dot, 0.0, 1.0))))
