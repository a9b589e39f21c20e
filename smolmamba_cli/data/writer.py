"""Write episodes as a LeRobot v3 dataset with lerobot's own LeRobotDataset, whole or not at all: the one
writer of the datasets smva records (the tiny LIBERO one, Meta-World's expert demonstrations)."""

from __future__ import annotations

import shutil
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from ..errors import UserError


def write_episodes(root: Path, episodes: Iterable[list[dict]], features: Callable[[dict], dict], fps: int) -> Path:
    """Write episodes (lists of frames {dataset key: value, "task": text}) at `root`. `features(frame)` gives
    the dataset's features from the first frame (a camera's size is known once a frame is). The dataset is
    built beside `root` and moved there only when finalized, so a failed recording leaves nothing."""
    from lerobot.datasets import LeRobotDataset

    root = Path(root).expanduser()
    if root.exists():
        raise UserError(f"{root} already exists")
    root.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.", dir=root.parent))
    try:
        ds = None
        for frames in episodes:
            if ds is None:
                ds = LeRobotDataset.create(
                    f"local/{root.name}", fps=fps, features=features(frames[0]), root=tmp / "d", use_videos=True
                )
            for frame in frames:
                ds.add_frame(frame)
            ds.save_episode()
        if ds is None:
            raise UserError("no episodes to write")
        ds.finalize()  # writes the parquet footers: without it the files do not read back
        shutil.rmtree(tmp / "d" / "images", ignore_errors=True)  # frames already encoded into the MP4s
        (tmp / "d").rename(root)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return root
