"""The tiny dataset: the simulator-recorded one, and a variant without observation.state."""

import fcntl
from pathlib import Path

import numpy as np
import pytest


@pytest.fixture(scope="session")
def tiny_root():
    """The simulator-recorded tiny dataset (cached across sessions in the smva cache).

    pytest-xdist workers share the cache: a lock beside it lets the first record it while the others wait,
    rather than each recording its own copy and all but one failing to move it into place."""
    from smolmamba_cli.data.tiny_dataset import build_tiny_dataset, default_tiny_dataset_dir

    root = default_tiny_dataset_dir()
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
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
