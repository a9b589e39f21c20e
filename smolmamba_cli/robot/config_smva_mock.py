"""The `smva_mock` robot's config, registered with lerobot's RobotConfig (`--robot.type=smva_mock`).

lerobot finds the robot class from this module's name (`config_smva_mock` -> `smva_mock`, class name
without "Config"): see lerobot.utils.import_utils.make_device_from_device_class.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from lerobot.robots import RobotConfig

# An SO-101 arm's joints, as lerobot's so101_follower names its motors.
SO101_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")


@RobotConfig.register_subclass("smva_mock")
@dataclass(kw_only=True)
class SmvaMockConfig(RobotConfig):
    joints: list[str] = field(default_factory=lambda: list(SO101_JOINTS))
    # Not `cameras`: RobotConfig reads a field of that name as real camera configs.
    camera_names: list[str] = field(default_factory=lambda: ["front", "wrist"])
    camera_height: int = 48
    camera_width: int = 80
    # Seconds each send_action takes, as a motor bus write would.
    step_latency_s: float = 0.0
    # A JSONL file receiving every action sent (time, joint values); none when unset.
    action_log: Path | None = None

    def __post_init__(self):
        super().__post_init__()
        if not self.joints or len(set(self.joints)) != len(self.joints):
            raise ValueError(f"smva_mock needs distinct joint names, got {self.joints}")
        if self.camera_height < 1 or self.camera_width < 1 or self.step_latency_s < 0:
            raise ValueError("smva_mock needs positive camera sizes and a latency of at least 0")
