"""The Meta-World suites: lerobot's difficulty groups (easy 28, medium 11, hard 6, very hard 5 tasks) and
MT50, all 50 in that order, named `metaworld_<group>`.

The groups, task names and instructions are lerobot 0.6.1's (`lerobot/envs/metaworld_config.json`, read
as a file: importing `lerobot.envs.metaworld` loads MuJoCo, too slow for a listing). The step limit is what
lerobot-eval runs: it reads `MetaworldEnv._max_episode_steps` (500), not the env config's
`episode_length` (400), which nothing reads for Meta-World.
"""

from __future__ import annotations

import functools
import json
from importlib.util import find_spec
from pathlib import Path

from ..errors import UserError
from ..libero.suites import SuiteInfo, Task, did_you_mean

PREFIX = "metaworld_"
DIFFICULTIES = ("easy", "medium", "hard", "very_hard")
MT50 = PREFIX + "mt50"
SUITES = (*(PREFIX + d for d in DIFFICULTIES), MT50)
MAX_STEPS = 500  # lerobot's MetaworldEnv._max_episode_steps; a test checks it against the class


def is_metaworld(suite: str) -> bool:
    return suite.startswith(PREFIX)


@functools.cache
def lerobot_config() -> dict:
    """lerobot's Meta-World table: TASK_DESCRIPTIONS, DIFFICULTY_TO_TASKS, TASK_POLICY_MAPPING, ..."""
    path = Path(find_spec("lerobot").origin).parent / "envs" / "metaworld_config.json"
    return json.loads(path.read_text(encoding="utf-8"))


def task_names(suite: str) -> list[str]:
    """The env names of a suite's tasks (e.g. 'button-press-v3'), task id = position."""
    groups = lerobot_config()["DIFFICULTY_TO_TASKS"]
    if suite == MT50:
        return [name for d in DIFFICULTIES for name in groups[d]]
    if suite not in SUITES:
        raise UserError(f"unknown suite {suite!r}{did_you_mean(suite, SUITES)}: `smva suites` lists them")
    return list(groups[suite[len(PREFIX) :]])


def suite_info(suite: str) -> SuiteInfo:
    """A suite as `smva suites` shows it: no init states (a seed places the objects), lerobot-eval's limit."""
    return SuiteInfo(suite, None, None, None, len(task_names(suite)), (), MAX_STEPS, None)


def suite_tasks(suite: str, task_ids: list[int] | None = None) -> list[Task]:
    """A suite's tasks (all, or the given ids); `language` is lerobot's instruction for the task."""
    names = task_names(suite)
    ids = list(range(len(names))) if task_ids is None else task_ids
    bad = [i for i in ids if not 0 <= i < len(names)]
    if bad:
        raise UserError(f"{suite} has tasks 0-{len(names) - 1}; no task {bad[0]}")
    describe = lerobot_config()["TASK_DESCRIPTIONS"]
    return [Task(suite, i, names[i], describe[names[i]]) for i in ids]


def difficulty(task_name: str) -> str:
    """The difficulty group of a task name (for per-difficulty tables of MT50 results)."""
    groups = lerobot_config()["DIFFICULTY_TO_TASKS"]
    return next(d for d in DIFFICULTIES if task_name in groups[d])


def as_reported(suite: str, task_id: int) -> tuple[str, int]:
    """Where SmolVLA's tables put a task: MT50's task under its difficulty suite (easy, medium, hard, very
    hard; the average over all 50 is the overall row), any other suite's where it is."""
    if suite != MT50:
        return suite, task_id
    name = task_names(MT50)[task_id]
    group = PREFIX + difficulty(name)
    return group, task_names(group).index(name)
