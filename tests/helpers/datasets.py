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
