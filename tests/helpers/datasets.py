"""The tiny dataset: the simulator-recorded one, and a variant without observation.state."""

from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_root():
    """The simulator-recorded tiny dataset (cached across sessions in the smva cache; pytest-xdist workers
    share it, and build_tiny_dataset lets the first record it while the others wait)."""
    from smolmamba_cli.data.tiny_dataset import build_tiny_dataset

    return build_tiny_dataset()


def write_stateless_dataset(root: Path) -> Path:
    """A 3-frame LeRobot dataset shaped like the tiny one but without observation.state."""
    from lerobot.datasets import LeRobotDataset

    from smolmamba_cli.data.datasets import ACTION, IMAGE, IMAGE2, STATE
    from smolmamba_cli.data.tiny_dataset import FPS, features

    feats = {k: v for k, v in features("lerobot").items() if k != STATE}
    ds = LeRobotDataset.create("local/nostate", fps=FPS, features=feats, root=root, use_videos=True)
    for _ in range(3):
        ds.add_frame(
            {
                IMAGE: np.zeros((64, 64, 3), np.uint8),
                IMAGE2: np.zeros((64, 64, 3), np.uint8),
                ACTION: np.zeros(7, np.float32),
                "task": "open the middle drawer of the cabinet",
            }
        )
    ds.save_episode()
    ds.finalize()
    return root


SO101_JOINTS = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
SO101_CAMERAS = {"front": (48, 80), "wrist": (48, 80)}  # (height, width): not LIBERO's square 256 nor 64


def write_so101_dataset(root: Path, episodes: int = 2, frames: int = 30, fps: int = 30) -> Path:
    """A LeRobot dataset shaped as lerobot-record writes an SO-101 arm's: 6 joint positions as state and
    action, two cameras at 48x80, features built by lerobot's own `hw_to_dataset_features`. The action is
    the next state of a random walk and the cameras show the state, so a policy can learn from them."""
    from lerobot.datasets import LeRobotDataset
    from lerobot.utils.feature_utils import hw_to_dataset_features

    joints = {f"{j}.pos": float for j in SO101_JOINTS}
    hw = {**joints, **{name: (*size, 3) for name, size in SO101_CAMERAS.items()}}
    feats = {**hw_to_dataset_features(hw, "observation"), **hw_to_dataset_features(joints, "action")}
    ds = LeRobotDataset.create("local/so101", fps=fps, features=feats, root=root, robot_type="so101_follower")
    rng = np.random.default_rng(0)
    for _ in range(episodes):
        state = rng.uniform(-30, 30, len(SO101_JOINTS)).astype(np.float32)
        for _ in range(frames):
            action = (state + rng.normal(0, 2, state.shape)).astype(np.float32)
            frame = {"observation.state": state, "action": action, "task": "pick up the cube"}
            for name, (h, w) in SO101_CAMERAS.items():
                frame[f"observation.images.{name}"] = np.full((h, w, 3), state[:3] + 128, np.uint8)
            ds.add_frame(frame)
            state = action
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def so101_root(tmp_path_factory) -> Path:
    return write_so101_dataset(tmp_path_factory.mktemp("so101") / "so101")
