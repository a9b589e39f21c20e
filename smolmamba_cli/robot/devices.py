"""A lerobot robot built from `--robot.*` arguments, with the registry lerobot-rollout itself has: its
robots, the third-party plugins (this project's `smva_mock` among them). Building one opens no port."""

from __future__ import annotations

import contextlib
import dataclasses
import io

from ..errors import UserError

PREFIX = "--robot."


def robot_from_args(args: list[str]):
    """The Robot that `lerobot-rollout ARGS` would connect to; a bad argument is a UserError."""
    import draccus
    from lerobot.robots import RobotConfig
    from lerobot.robots.utils import make_robot_from_config
    from lerobot.scripts import lerobot_rollout  # noqa: F401 (registers every robot type it knows)
    from lerobot.utils.import_utils import register_third_party_plugins

    register_third_party_plugins()
    stray = [a for a in args if not a.startswith(PREFIX)]
    if stray:
        shown = " ".join(stray)
        raise UserError(f"unexpected argument(s) {shown}: pass the robot as robot.type=... and robot.KEY=... options")
    if not any(a.startswith(PREFIX + "type=") for a in args):
        raise UserError("no robot: pass its robot.type=TYPE option (e.g. smva_mock, so101_follower)")
    # As lerobot-rollout parses it: a `robot` field of a config dataclass.
    holder = dataclasses.make_dataclass("RobotArgs", [("robot", RobotConfig)])
    said = io.StringIO()
    try:
        with contextlib.redirect_stderr(said):  # draccus prints its usage before it exits
            config = draccus.parse(holder, args=args).robot
        return make_robot_from_config(config)
    except SystemExit:
        reason = (said.getvalue().strip().splitlines() or ["bad arguments"])[-1].split("error: ", 1)[-1]
        raise UserError(f"cannot build the robot: {reason}") from None
    except Exception as exc:  # the robot's own refusal (a bad joint list, a missing port)
        raise UserError(f"cannot build the robot: {exc}".replace("\n", " ")) from None
