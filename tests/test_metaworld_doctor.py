"""`smva doctor --benchmark metaworld`: the pins of Meta-World's stack, and the scripted experts at seed 0."""

import json
import sys
from pathlib import Path

import pytest

from smolmamba_cli.evaluation import metaworld_doctor, stack
from smolmamba_cli.metaworld.suites import suite_tasks

ROOT = Path(__file__).resolve().parents[1]


def test_pins_are_the_constraints():
    lines = (ROOT / "constraints.txt").read_text().splitlines()
    pins = dict(line.strip().split("==") for line in lines if "==" in line)
    assert {p: pins[p] for p in stack.METAWORLD_PINNED} == stack.METAWORLD_PINNED


def test_versions_check_names_each_mismatch():
    found = {**metaworld_doctor.installed(), "metaworld": "3.1.0", "mujoco": None}
    check = metaworld_doctor.check_versions(found)
    assert check.status == "fail"
    assert "metaworld 3.1.0 (pinned 3.0.0)" in check.detail and "mujoco not installed" in check.detail
    assert metaworld_doctor.check_versions().status == "ok"  # this machine runs the pins


def _doctor(monkeypatch, capsys, *argv):
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", ["smva", "doctor", *argv])
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    return exc.value.code, out, err


@pytest.mark.sim
def test_the_experts_succeed_at_seed_0(monkeypatch, capsys):
    code, out, _ = _doctor(monkeypatch, capsys, "--benchmark", "metaworld", "--tasks", "button-press,drawer-close",
                           "--checks", "versions,experts", "--json")  # fmt: skip
    report = json.loads(out)
    assert code == 0 and report["ok"] and [c["name"] for c in report["checks"]] == ["versions", "experts"]
    steps = report["checks"][1]["data"]["steps"]
    assert steps == {name: metaworld_doctor.load_reference()[name] for name in ("button-press-v3", "drawer-close-v3")}
    assert report["checks"][1]["status"] == "ok"  # the same steps as on the reference stack


@pytest.mark.sim
def test_a_failing_expert_is_named(monkeypatch):
    """button-press-topdown's expert run on button-press (a real scripted policy, the wrong one: it presses
    down, the button faces the robot) never presses it."""
    from lerobot.envs.metaworld import MetaworldEnv
    from metaworld.policies import SawyerButtonPressTopdownV3Policy

    def wrong_expert(env, *args, **kwargs):
        init(env, *args, **kwargs)
        if env.task == "button-press-v3":
            env.expert_policy = SawyerButtonPressTopdownV3Policy()

    init = MetaworldEnv.__init__
    monkeypatch.setattr(MetaworldEnv, "__init__", wrong_expert)
    check = metaworld_doctor.check_experts(suite_tasks("metaworld_easy", [0]))
    assert check.status == "fail" and check.detail == "the scripted expert fails at seed 0 on 1: button-press-v3"


def test_the_verdict_is_against_the_reference(monkeypatch):
    """Stands in for the simulator: each task's expert takes its reference steps, soccer's 70."""
    reference = metaworld_doctor.load_reference()
    assert set(reference) == {t.name for t in suite_tasks("metaworld_mt50")}
    assert [name for name, n in reference.items() if n is None] == ["soccer-v3", "stick-pull-v3"]
    simulated = {**reference, "button-press-v3": 63}
    monkeypatch.setattr(metaworld_doctor, "expert_steps", lambda task: simulated[task.name])
    check = metaworld_doctor.check_experts(suite_tasks("metaworld_mt50"))
    assert check.status == "warn"
    assert check.detail == (
        "the scripted expert succeeds on 48 of 50 task(s) at seed 0; fails as on the reference stack on "
        "soccer-v3, stick-pull-v3; other step counts than the reference on button-press-v3"
    )
    assert metaworld_doctor.check_experts(suite_tasks("metaworld_easy", [1, 2])).status == "ok"
    simulated["button-press-v3"] = None
    assert metaworld_doctor.check_experts(suite_tasks("metaworld_easy", [0])).status == "fail"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--benchmark", "isaac"], "--benchmark 'isaac': choose libero or metaworld"),
        (["--tasks", "button-press"], "--tasks is for --benchmark metaworld"),
        (["--benchmark", "metaworld", "--quick"], "are LIBERO's physics check's"),
        (["--benchmark", "metaworld", "--tasks", "nope"], "unknown Meta-World task 'nope'"),
        (["--benchmark", "metaworld", "--checks", "physics"], "unknown check(s) physics"),
    ],
)
def test_bad_input_is_one_line(monkeypatch, capsys, args, message):
    code, _, err = _doctor(monkeypatch, capsys, *args)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1
