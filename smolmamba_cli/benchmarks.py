"""The benchmarks smva runs, LIBERO and Meta-World, behind one interface: the one place that routes a
suite (or its task, env or observation) to its benchmark's room, libero/ or metaworld/.

A suite is Meta-World's when its name starts with `metaworld_`. A sweep runs one benchmark: its protocol
(step limits, settle steps, what is rendered, the simulator's versions) describes one.
"""

from __future__ import annotations

import contextlib

from .errors import UserError
from .libero import env as libero_env
from .libero import suites as libero_suites
from .libero.suites import SuiteInfo, Task
from .metaworld import env as metaworld_env
from .metaworld import suites as metaworld_suites
from .metaworld.suites import is_metaworld

# What lerobot's Meta-World env does before the policy's first step: nothing (LIBERO settles 10 steps).
METAWORLD_SETTLE_STEPS = 0
# A real robot's rollouts (issue 34, `smva robot import`): one suite `robot:<task>` per task text, its only
# task 0, so that two models' datasets pair on the task whatever order their own task indices have.
ROBOT_PREFIX = "robot:"
SUITE_WIDTH = 64  # results.schema.Rollout.suite


def is_robot(suite: str) -> bool:
    return suite.startswith(ROBOT_PREFIX)


def robot_suite(task: str) -> str:
    """The suite of a robot task: its text lower-cased, each run of other characters than letters and digits
    one '-' (a comma would split a suite list), cut to the column's width."""
    import re

    slug = re.sub(r"[^a-z0-9]+", "-", task.lower()).strip("-")
    if not slug:
        raise UserError(f"robot task {task!r} has no letter or digit to name its suite")
    return (ROBOT_PREFIX + slug)[:SUITE_WIDTH]


# Seconds between two control steps: LIBERO's simulator steps at 20 Hz, lerobot's MetaworldEnv at 80 (its
# render_fps, the rate its datasets are recorded at). A call's latency in control steps is taken at it.
CONTROL_DT = {"libero": 1 / 20, "metaworld": 1 / 80}


def control_dt(suite: str) -> float | None:
    """The control period of a suite's env; None for a robot's (its fps is in the rollouts' protocol)."""
    if is_robot(suite):
        return None
    return CONTROL_DT["metaworld" if is_metaworld(suite) else "libero"]


def suite_tasks(suite: str, task_ids: list[int] | None = None) -> list[Task]:
    room = metaworld_suites if is_metaworld(suite) else libero_env
    return room.suite_tasks(suite, task_ids)


def trial_limit(task: Task) -> int | None:
    """How many trials a task has starts for: LIBERO's init states; None for Meta-World, where a seed places
    the objects and any trial number has one."""
    return None if is_metaworld(task.suite) else len(libero_env.init_states(task))


def max_steps(suite: str) -> int | None:
    return metaworld_suites.MAX_STEPS if is_metaworld(suite) else libero_suites.max_steps(suite)


def make_env(task: Task, camera_size: tuple[int, int]):
    room = metaworld_env if is_metaworld(task.suite) else libero_env
    return room.make_env(task, camera_size)


def EnvPool() -> libero_env.EnvPool:  # noqa: N802 - it stands for the class it builds
    """An env pool whose envs are each task's own benchmark's."""
    return libero_env.EnvPool(make_env)


def policy_inputs(observations: list[dict], language: str) -> dict:
    """Raw observations -> the policy's batch. The observation says its benchmark as lerobot reads it:
    LIBERO's `pixels` is a dict of cameras, Meta-World's one image."""
    room = libero_env if isinstance(observations[0]["pixels"], dict) else metaworld_env
    return room.policy_inputs(observations, language)


def view_frame(observation: dict):
    room = libero_env if isinstance(observation["pixels"], dict) else metaworld_env
    return room.view_frame(observation)


@contextlib.contextmanager
def camera_renders(on: bool):
    """Both rooms' render switches (each is a thread-local flag; a step consults only its own env's)."""
    with libero_env.camera_renders(on), metaworld_env.camera_renders(on):
        yield


def suite_info(suite: str) -> SuiteInfo:
    if is_robot(suite):  # a robot task: one task, no init states or step limit of a simulator
        return SuiteInfo(suite, None, None, None, 1, (), None, None)
    return metaworld_suites.suite_info(suite) if is_metaworld(suite) else libero_suites.suite_info(suite)


def all_suites() -> list[SuiteInfo]:
    """LIBERO's registered suites, then Meta-World's."""
    return libero_suites.all_suites() + [metaworld_suites.suite_info(s) for s in metaworld_suites.SUITES]


def groups() -> dict[str, list[str]]:
    return {**libero_suites.groups(), "metaworld:all": list(metaworld_suites.SUITES[:-1])}


def parse_suites(spec: str | None, *, usable_only: bool = True) -> list[str]:
    """libero.suites.parse_suites, with Meta-World's suite names and its group `metaworld:all` (the four
    difficulties); a spec mixing the two benchmarks is refused (see the module docstring)."""
    items = [] if spec is None else [s.strip() for s in spec.split(",") if s.strip()]
    if items and all(is_robot(i) for i in items):  # robot tasks are what the imported rollouts name
        return list(dict.fromkeys(items))
    theirs = [i for i in items if is_metaworld(i) or i == "metaworld:all"]
    if not theirs:
        return libero_suites.parse_suites(spec, usable_only=usable_only)
    if len(theirs) < len(items):
        raise UserError(f"suites {spec!r} mix LIBERO and Meta-World: sweep each benchmark on its own")
    out = [s for i in theirs for s in (groups()[i] if i == "metaworld:all" else [i])]
    for suite in out:
        metaworld_suites.task_names(suite)  # an unknown name is a UserError
    return list(dict.fromkeys(out))


def known_suite(suite: str) -> bool:
    return is_robot(suite) or suite in metaworld_suites.SUITES or libero_suites.known_suite(suite)


def settle_steps(suites) -> int:
    return METAWORLD_SETTLE_STEPS if any(is_metaworld(s) for s in suites) else libero_env.SETTLE_STEPS


def camera_label(suites, camera_size: tuple[int, int]) -> str:
    """The protocol's camera_size: what the env renders. LIBERO renders the policy's size; Meta-World
    its own (lerobot ignores the size it is given), from its corner2 camera."""
    if any(is_metaworld(s) for s in suites):
        height, width = metaworld_env.RENDERED_SIZE
        return f"{height}x{width} {metaworld_env.CAMERA}"
    return f"{camera_size[0]}x{camera_size[1]}"


def simulator_versions(suites) -> dict[str, str | None]:
    """Versions a Meta-World protocol adds to the common ones (LIBERO's protocols keep theirs unchanged)."""
    if not any(is_metaworld(s) for s in suites):
        return {}
    from importlib.metadata import PackageNotFoundError, version

    try:
        return {"metaworld": version("metaworld")}
    except PackageNotFoundError:
        return {"metaworld": None}
