"""`smva robot check`: a tiny SO-101-shaped checkpoint against the smva_mock robot: the features compared, the
cameras' --rename_map proposed, the lerobot-rollout command printed; what no rename maps is one line, exit 2."""

import json
import shlex

import pytest
from helpers.checkpoints import build_tiny_robot_checkpoint
from helpers.cli import smva
from typer.testing import CliRunner

from smolmamba_cli.cli import app


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory):
    return build_tiny_robot_checkpoint(tmp_path_factory.mktemp("ckpt") / "m1", "mamba")


def check(ckpt, tmp_path, *robot_args, extra=()):
    args = ["robot", "check", str(ckpt), "--robot.type=smva_mock", f"--robot.calibration_dir={tmp_path}", *robot_args]
    return CliRunner().invoke(app, [*args, *extra])


def test_a_fitting_robot_gets_the_rollout_command(ckpt, tmp_path):
    r = check(ckpt, tmp_path, extra=["--inference", "rtc", "--task", "pick up the cube"])
    assert r.exit_code == 0, r.output
    assert "observation.state: checkpoint (6,), robot (6,)" in r.output
    command = shlex.split(r.output.strip().splitlines()[-1])
    assert command[:3] == ["lerobot-rollout", "--strategy.type=base", f"--policy.path={ckpt}"]
    assert "--inference.type=rtc" in command and "--task=pick up the cube" in command
    assert not any(a.startswith("--rename_map") for a in command)


def test_other_camera_names_get_a_rename_map(ckpt, tmp_path):
    r = check(ckpt, tmp_path, "--robot.camera_names=[top,side,extra]")
    assert r.exit_code == 0, r.output
    command = shlex.split(r.output.strip().splitlines()[-1])
    (rename,) = [a.split("=", 1)[1] for a in command if a.startswith("--rename_map=")]
    # Robot key -> policy key, paired in name order once equal names are matched.
    assert json.loads(rename) == {
        "observation.images.extra": "observation.images.front",
        "observation.images.side": "observation.images.wrist",
    }
    assert "unused by the checkpoint: observation.images.top" in r.output


@pytest.mark.parametrize(
    "robot_args, message",
    [
        (
            ["--robot.joints=[a,b,c,d,e,f,g,h]"],
            "the checkpoint takes 6 state values (observation.state), robot smva_mock has 8",
        ),
        (["--robot.camera_names=[front]"], "the checkpoint reads 2 cameras"),
        (["--robot.type=nope"], "cannot build the robot: argument --robot.type: invalid choice: 'nope'"),
    ],
)
def test_what_no_rename_maps_is_one_line(ckpt, tmp_path, robot_args, message):
    r = smva("robot", "check", str(ckpt), "--robot.type=smva_mock", f"--robot.calibration_dir={tmp_path}", *robot_args)
    assert r.returncode == 2 and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not r.stdout, r.stderr
