"""Does a checkpoint fit a robot? Its policy features against the features lerobot-rollout builds from the
robot (lerobot's `hw_to_dataset_features`, as in lerobot.rollout.context): the state and action widths
must be equal; cameras of other names are paired by a proposed `--rename_map` (robot key -> policy key,
lerobot's direction). What no rename can fix is a UserError of one line."""

from __future__ import annotations

import dataclasses
import json
import shlex

from ..errors import UserError

STATE, ACTION, CAMERA_PREFIX = "observation.state", "action", "observation.images."


@dataclasses.dataclass(frozen=True)
class Fit:
    """policy/robot: {feature key: shape}; rename_map: robot camera key -> policy camera key."""

    policy: dict[str, tuple]
    robot: dict[str, tuple]
    rename_map: dict[str, str]


def robot_features(robot) -> dict[str, tuple]:
    """{key: shape} of what lerobot-rollout feeds the policy from this robot, and the action it sends."""
    from lerobot.utils.feature_utils import hw_to_dataset_features

    # lerobot-rollout keeps only cameras and .pos/.vel joints (rollout.context.build_rollout_context).
    obs = {
        k: v
        for k, v in robot.observation_features.items()
        if isinstance(v, tuple) or (v is float and k.endswith((".pos", ".vel")))
    }
    actions = {k: v for k, v in robot.action_features.items() if k.endswith((".pos", ".vel"))}
    feats = {**hw_to_dataset_features(obs, "observation"), **hw_to_dataset_features(actions, "action")}
    return {k: tuple(f["shape"]) for k, f in feats.items()}


def policy_features(config) -> dict[str, tuple]:
    """{key: shape} of a checkpoint's inputs and outputs; cameras as the robot gives them, (H, W, C)."""
    out = {}
    for key, feature in {**config.input_features, **config.output_features}.items():
        shape = tuple(feature.shape)
        out[key] = (shape[1], shape[2], shape[0]) if key.startswith(CAMERA_PREFIX) else shape
    return out


def fit(policy: dict[str, tuple], robot: dict[str, tuple], robot_type: str) -> Fit:
    """The comparison, or a UserError naming the first mismatch no rename map (lerobot's rename_map) can map."""
    for key, what in ((STATE, "state values"), (ACTION, "action values")):
        want, have = policy.get(key), robot.get(key)
        if want is not None and want != have:
            raise UserError(
                f"the checkpoint takes {want[0]} {what} ({key}), robot {robot_type} has "
                f"{'none' if have is None else have[0]}: no rename map can map that (train on this robot's data)"
            )
    wanted = sorted(k for k in policy if k.startswith(CAMERA_PREFIX))
    given = sorted(k for k in robot if k.startswith(CAMERA_PREFIX))
    if len(given) < len(wanted):
        raise UserError(
            f"the checkpoint reads {len(wanted)} cameras ({', '.join(wanted)}), robot {robot_type} has "
            f"{len(given)} ({', '.join(given) or 'none'})"
        )
    # Same names pair with each other; the rest pair in name order (a proposal: check which camera is which).
    unmatched_policy = [k for k in wanted if k not in given]
    unmatched_robot = [k for k in given if k not in wanted]
    return Fit(policy, robot, dict(zip(unmatched_robot, unmatched_policy, strict=False)))


def rollout_command(checkpoint: str, robot_args: list[str], rename_map: dict, task: str, inference: str) -> str:
    """The lerobot-rollout command line that deploys the checkpoint on the robot."""
    args = ["lerobot-rollout", "--strategy.type=base", f"--policy.path={checkpoint}", *robot_args]
    if rename_map:
        args.append(f"--rename_map={json.dumps(rename_map)}")
    if inference == "rtc":
        args.append("--inference.type=rtc")
    args += [f"--task={task}", "--duration=60"]
    return " ".join(shlex.quote(a) for a in args)
