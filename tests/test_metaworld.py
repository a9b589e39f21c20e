"""The Meta-World registry and its routing, without the simulator."""

import pytest

from smolmamba_cli import benchmarks
from smolmamba_cli.errors import UserError
from smolmamba_cli.metaworld import suites


def test_suites_are_lerobots_difficulty_groups():
    counts = {s: benchmarks.suite_info(s).n_tasks for s in suites.SUITES}
    assert counts == {
        "metaworld_easy": 28,
        "metaworld_medium": 11,
        "metaworld_hard": 6,
        "metaworld_very_hard": 5,
        "metaworld_mt50": 50,
    }
    names = suites.task_names("metaworld_mt50")
    assert len(set(names)) == 50 and names[:28] == suites.task_names("metaworld_easy")
    assert {suites.difficulty(n) for n in suites.task_names("metaworld_hard")} == {"hard"}


def test_step_limit_is_lerobot_evals():
    from lerobot.envs.metaworld import MetaworldEnv

    assert benchmarks.max_steps("metaworld_easy") == MetaworldEnv("button-press-v3")._max_episode_steps == 500


def test_tasks_carry_lerobots_instructions():
    from lerobot.envs.metaworld import TASK_DESCRIPTIONS

    (task,) = benchmarks.suite_tasks("metaworld_easy", [0])
    assert (task.suite, task.task_id, task.name) == ("metaworld_easy", 0, "button-press-v3")
    assert task.language == TASK_DESCRIPTIONS["button-press-v3"]
    assert benchmarks.trial_limit(task) is None
    with pytest.raises(UserError, match="has tasks 0-4; no task 5"):
        benchmarks.suite_tasks("metaworld_very_hard", [5])


def test_suite_specs():
    assert benchmarks.parse_suites("metaworld:all") == [s for s in suites.SUITES if s != "metaworld_mt50"]
    assert benchmarks.parse_suites("metaworld_mt50,metaworld_mt50") == ["metaworld_mt50"]
    assert benchmarks.parse_suites("libero_object") == ["libero_object"]
    with pytest.raises(UserError, match="mix LIBERO and Meta-World"):
        benchmarks.parse_suites("libero_object,metaworld_easy")
    with pytest.raises(UserError, match="did you mean metaworld_easy"):
        benchmarks.parse_suites("metaworld_eesy")


def test_protocol_describes_what_is_rendered():
    assert benchmarks.camera_label(["metaworld_easy"], (64, 64)) == "480x480 corner2"
    assert benchmarks.camera_label(["libero_goal"], (64, 96)) == "64x96"
    assert benchmarks.settle_steps(["metaworld_easy"]) == 0 and benchmarks.settle_steps(["libero_goal"]) == 10
    assert benchmarks.simulator_versions(["metaworld_easy"]) == {"metaworld": "3.0.0"}
    assert benchmarks.simulator_versions(["libero_goal"]) == {}
