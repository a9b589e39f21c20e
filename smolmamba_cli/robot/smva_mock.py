"""`smva_mock`: a lerobot Robot with no hardware, for deploying a checkpoint through lerobot's own tools
(lerobot-rollout, the async robot client) in CI. Its joints take every position they are sent (a perfect
position controller), its cameras show the joint state, each action can take a set time, and every action
goes to a JSONL log that a test (or a user) reads back."""

from __future__ import annotations

import json
import time

import numpy as np
from lerobot.robots import Robot

from .config_smva_mock import SmvaMockConfig


class SmvaMock(Robot):
    config_class = SmvaMockConfig
    name = "smva_mock"

    def __init__(self, config: SmvaMockConfig):
        super().__init__(config)
        self.config = config
        self.state = np.zeros(len(config.joints), np.float32)
        self.connected = False
        self.log = None

    @property
    def observation_features(self) -> dict:
        size = (self.config.camera_height, self.config.camera_width, 3)
        return {**self.action_features, **{name: size for name in self.config.camera_names}}

    @property
    def action_features(self) -> dict:
        return {f"{joint}.pos": float for joint in self.config.joints}

    @property
    def is_connected(self) -> bool:
        return self.connected

    @property
    def is_calibrated(self) -> bool:
        return True

    def connect(self, calibrate: bool = True) -> None:
        if self.config.action_log is not None:
            self.log = open(self.config.action_log, "a", encoding="utf-8")  # noqa: SIM115 (closed by disconnect)
        self.connected = True

    def calibrate(self) -> None:
        """Nothing to calibrate."""

    def configure(self) -> None:
        """Nothing to configure."""

    def get_observation(self) -> dict:
        if not self.connected:
            raise ConnectionError("smva_mock is not connected")
        obs = {f"{joint}.pos": float(v) for joint, v in zip(self.config.joints, self.state, strict=True)}
        # A picture that changes with the state: each camera a different function of it.
        for k, name in enumerate(self.config.camera_names):
            level = np.uint8(int(128 + 10 * float(np.sum(self.state)) + 40 * k) % 256)
            obs[name] = np.full((self.config.camera_height, self.config.camera_width, 3), level, np.uint8)
        return obs

    def send_action(self, action: dict) -> dict:
        if not self.connected:
            raise ConnectionError("smva_mock is not connected")
        if self.config.step_latency_s:
            time.sleep(self.config.step_latency_s)
        self.state = np.array([float(action[f"{joint}.pos"]) for joint in self.config.joints], np.float32)
        if self.log is not None:
            values = {joint: float(v) for joint, v in zip(self.config.joints, self.state, strict=True)}
            self.log.write(json.dumps({"t": time.time(), "action": values}) + "\n")
            self.log.flush()  # a reader (the test, a user's tail -f) sees each action as it is sent
        return action

    def disconnect(self) -> None:
        if self.log is not None:
            self.log.close()
            self.log = None
        self.connected = False
