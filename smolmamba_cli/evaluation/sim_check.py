"""The physics check: settle LIBERO scenes and compare every object's pose with the shipped reference.

The reference (`reference_poses.json` beside this module) holds, for every task of the four suites and
init states 0-9, the pose of each movable object after the settle steps under the pinned simulator
stack; `scripts/make_reference_poses.py` makes it. A MuJoCo release that changes contacts moves them:
under mujoco 3.17.0 the bowl of libero_spatial task 5 slides off its ramekin and the bottles of
libero_10 task 0 fly up, both within the 10 settle steps.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterable
from pathlib import Path

from ..errors import UserError
from ..libero.env import SETTLE_STEPS, suite_tasks
from ..libero.suites import Task
from .settle import PhysicsEnv, Pose, angle_deg, pose_problem, position_mm

REFERENCE_PATH = Path(__file__).with_name("reference_poses.json")
REFERENCE_FORMAT = 1
REFERENCE_INIT_STATES = range(10)
# The scenes that moved under mujoco 3.17.0 (measured): the quick check settles these.
QUICK_SCENES = (("libero_spatial", 5, 0), ("libero_10", 0, 0))
# Two runs of one stack agree to 0.0 mm; a moved contact shows as centimetres. These leave room for
# last-digit differences between CPUs and catch any object that really moved.
TOL_MM = 2.0
TOL_DEG = 2.0
# Bumped when compare() judges differently, so that verdicts cached under the old rules are not reused
# (2: a NaN or degenerate pose drifts).
COMPARE_RULES = 2

Scenes = dict[str, dict[int, dict[int, dict[str, Pose]]]]  # suite -> task -> init state -> body -> pose


@dataclasses.dataclass(frozen=True)
class Drift:
    """One object that ended away from its reference pose, or whose pose cannot be compared with it."""

    suite: str
    task_id: int
    init_state: int
    body: str
    mm: float | None  # None: not compared (see problem)
    deg: float | None
    problem: str = ""  # why not: the body is missing on one side, or a pose is no pose (settle.pose_problem)


def measure(
    scenes: Iterable[tuple[Task, list[int]]], progress: Callable[[Task, int, int], None] | None = None
) -> Scenes:
    """Settle each task's init states in one physics-only env per task; poses by suite/task/init state."""
    out: Scenes = {}
    for task, ks in scenes:
        env = PhysicsEnv(task)
        try:
            for k in ks:
                out.setdefault(task.suite, {}).setdefault(task.task_id, {})[k] = env.settle(k)
                if progress:
                    progress(task, k, len(ks))
        finally:
            env.close()
    return out


def scenes_to_settle(full: bool) -> list[tuple[Task, list[int]]]:
    """What the check settles: every task x init states 0-9, or the quick scenes."""
    from ..libero.suites import BASE_SUITES

    if full:
        return [(t, list(REFERENCE_INIT_STATES)) for s in BASE_SUITES for t in suite_tasks(s)]
    return [(suite_tasks(s, [i])[0], [k]) for s, i, k in QUICK_SCENES]


def compare(reference: Scenes, measured: Scenes, tol_mm: float = TOL_MM, tol_deg: float = TOL_DEG) -> list[Drift]:
    """Every object of the measured scenes whose pose differs from the reference beyond tolerance."""
    drifts = []
    for suite, tasks in measured.items():
        for task_id, states in tasks.items():
            for k, poses in states.items():
                ref = reference.get(suite, {}).get(task_id, {}).get(k)
                if ref is None:
                    raise UserError(f"the reference table has no {suite} task {task_id} init state {k}")
                for body in sorted(set(ref) | set(poses)):
                    a, b = ref.get(body), poses.get(body)
                    problem = "missing" if a is None or b is None else _problem(a, b)
                    if problem:
                        drifts.append(Drift(suite, task_id, k, body, None, None, problem))
                        continue
                    mm, deg = position_mm(a, b), angle_deg(a, b)
                    if not (mm <= tol_mm and deg <= tol_deg):  # written so that a NaN drifts too
                        drifts.append(Drift(suite, task_id, k, body, mm, deg))
    return drifts


def _problem(reference: Pose, settled: Pose) -> str:
    return ", ".join(
        f"{side} pose {why}" for side, p in (("settled", settled), ("reference", reference)) if (why := pose_problem(p))
    )


def to_json(scenes: Scenes) -> dict:
    # Micrometres and 1e-6 of a quaternion: far below the tolerance, and a table that diffs well.
    return {
        suite: {
            str(t): {
                str(k): {body: [round(v, 6) for v in (*p.pos, *p.quat)] for body, p in sorted(poses.items())}
                for k, poses in sorted(states.items())
            }
            for t, states in sorted(tasks.items())
        }
        for suite, tasks in scenes.items()
    }


def from_json(doc: dict) -> Scenes:
    return {
        suite: {
            int(t): {
                int(k): {body: Pose(tuple(v[:3]), tuple(v[3:])) for body, v in poses.items()}
                for k, poses in states.items()
            }
            for t, states in tasks.items()
        }
        for suite, tasks in doc.items()
    }


def reference_document(scenes: Scenes, stack: dict[str, str]) -> dict:
    return {
        "format": REFERENCE_FORMAT,
        "stack": stack,
        "settle_steps": SETTLE_STEPS,
        "scene_seed": "sha256('suite/task/init_state')[:4], little-endian",
        "scenes": to_json(scenes),
    }


def load_reference(path: Path = REFERENCE_PATH) -> tuple[Scenes, dict]:
    """The reference scenes and the document's metadata (the stack that made it)."""
    try:
        doc = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise UserError(f"no reference pose table at {path}") from None
    except json.JSONDecodeError as e:
        raise UserError(f"{path} is not valid JSON ({e})") from None
    if doc.get("format") != REFERENCE_FORMAT or doc.get("settle_steps") != SETTLE_STEPS:
        raise UserError(f"{path} is a reference table of another format or settle protocol")
    return from_json(doc["scenes"]), {k: v for k, v in doc.items() if k != "scenes"}
