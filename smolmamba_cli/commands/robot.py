"""`smva robot check`: does a checkpoint fit a robot, and the lerobot-rollout command that deploys it."""

from __future__ import annotations

import typer

from .common import console, flag_errors

ROBOT_HELP = "Deploy checkpoints on robots through lerobot's own tools (lerobot-rollout)."
# The robot's arguments are lerobot's, passed on as they are (--robot.type=..., --robot.KEY=...).
ROBOT_ARGS = {"allow_extra_args": True, "ignore_unknown_options": True}


@flag_errors()
def check_cmd(
    ctx: typer.Context,
    checkpoint: str = typer.Argument(..., help="A checkpoint (pretrained_model dir, or a training output dir)."),
    task: str = typer.Option("TASK", "--task", help="The task text the printed command gives the policy."),
    inference: str = typer.Option("sync", "--inference", help="sync or rtc: the printed command's inference."),
):
    """Compare CHECKPOINT's features with the robot's (--robot.type=TYPE --robot.KEY=VALUE, as lerobot-rollout
    takes them), propose --rename_map for its cameras, and print the lerobot-rollout command."""
    from lerobot.configs import PreTrainedConfig

    from ..errors import UserError
    from ..experts.checkpoints import resolve_checkpoint
    from ..robot.check import fit, policy_features, robot_features, rollout_command
    from ..robot.devices import robot_from_args

    if inference not in ("sync", "rtc"):
        raise UserError(f"--inference must be sync or rtc, got {inference!r}")
    ckpt = resolve_checkpoint(checkpoint)
    robot = robot_from_args(list(ctx.args))
    config = PreTrainedConfig.from_pretrained(ckpt)
    result = fit(policy_features(config), robot_features(robot), robot.name)
    source = {policy_key: robot_key for robot_key, policy_key in result.rename_map.items()}
    for key in sorted(result.policy):
        robot_key = source.get(key, key)
        renamed = f" (its {robot_key})" if robot_key != key else ""
        console.print(f"{key}: checkpoint {result.policy[key]}, robot {result.robot[robot_key]}{renamed}", markup=False)
    unused = sorted(set(result.robot) - set(result.policy) - set(result.rename_map))
    if unused:
        console.print(f"unused by the checkpoint: {', '.join(unused)}", markup=False)
    console.print(rollout_command(str(ckpt), list(ctx.args), result.rename_map, task, inference), markup=False)
