"""`smva robot check`: does a checkpoint fit a robot, and the lerobot-rollout command that deploys it;
`smva robot import`: a lerobot-rollout dataset's episodes, labelled by an operator, as rollouts."""

from __future__ import annotations

from pathlib import Path

import typer

from .common import DbOption, console, flag_errors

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


@flag_errors()
def import_cmd(
    dataset: Path = typer.Argument(..., help="A lerobot-rollout episodic dataset (its local root)."),
    model: str = typer.Option(..., "--model", help="The model label its rollouts are stored under (e.g. B0, M1)."),
    seed: int = typer.Option(0, "--seed", help="The model's training seed."),
    trial: int | None = typer.Option(None, "--trial", help="The first episode's trial number; the next count up."),
    trials: str | None = typer.Option(None, "--trials", help="Instead: each episode's trial, comma-separated."),
    labels: Path | None = typer.Option(None, "--labels", help="The operator's CSV: episode,success (0 or 1)."),
    prompt: bool = typer.Option(False, "--prompt", help="Instead: ask the operator for each episode's success."),
    inference: str = typer.Option("sync", "--inference", help="sync or rtc: lerobot-rollout's --inference.type."),
    horizon: int = typer.Option(
        ..., "--horizon", help="Actions executed per chunk (n_action_steps, or RTC's horizon)."
    ),
    latency_ms: float | None = typer.Option(
        None, "--latency-ms", help="The policy calls' measured latency in ms (lerobot-rollout's log)."
    ),
    device: str | None = typer.Option(None, "--device", help="What computed the policy, as the protocol records it."),
    db: DbOption = None,
):
    """Store DATASET's episodes as rollouts of --model, each labelled a success or not by the operator, under
    a protocol naming the robot, its fps, cameras and inference. All or nothing."""
    from ..errors import UserError
    from ..results.store import all_or_nothing
    from ..robot.rollouts import (
        Deployment,
        read_dataset,
        read_labels,
        robot_protocol,
        rollout_records,
        store_rollouts,
        trial_numbers,
    )
    from ..specs import csv_list

    if (labels is None) == (not prompt):
        raise UserError("give --labels FILE or --prompt")
    data = read_dataset(dataset)
    numbers = trial_numbers(data, trial, csv_list(trials, int))
    run = Deployment(inference, horizon, latency_ms, device)
    if prompt:
        success = {
            e.index: typer.confirm(f"episode {e.index} ({e.task}, {e.frames} frames): success?") for e in data.episodes
        }
    else:
        success = read_labels(labels, data)
    records = rollout_records(data, model, seed, numbers, success, run)
    with all_or_nothing(db) as store:
        n = store_rollouts(store, records, robot_protocol(data, run), dataset)
    wins = sum(r.success for r in records)
    console.print(f"imported {n} rollouts of {model} seed {seed} from {dataset} ({wins} successes)", markup=False)
