"""A small LIBERO-shaped LeRobot dataset recorded from the real simulator, for tests and CPU runs.

Two episodes (two tasks, 60 frames each, 64x64 cameras, 10 fps like the hub's LIBERO datasets) driven
by a noisy scripted controller: the end effector moves towards a random goal near its start and the
gripper closes half-way. 60 frames hold whole 50-step chunks, so `smva probe` runs on it too. The
actions thus depend on what the cameras and the state show, so a policy's loss can fall. Observations
are exactly what evaluation feeds the policy (`libero.env.policy_inputs`: flipped images, 8-dim state).
Frames are stored as MP4 like `lerobot/libero`.

The default copy lives in the smva cache (`$SMVA_CACHE`, else ~/.cache/smva) and is recorded once;
other key layouts (`physical-intelligence`) are re-written from it without simulating again.
"""

from __future__ import annotations

import fcntl
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ..errors import UserError
from .datasets import ACTION, ALIASES, IMAGE, IMAGE2, STATE

FPS = 10
CAMERA_SIZE = (64, 64)
# Longer than a chunk (50) so that the probe finds whole demonstrated chunks: 11 start frames per episode.
# The simulator's steps are the cost of recording; 2 x 60 frames cost what 4 x 30 did.
FRAMES_PER_EPISODE = 60
EPISODES = (("libero_object", 0, 0), ("libero_goal", 0, 0))
VERSION = 2  # part of the cache dir name: bump when the recording changes

# Feature names of each layout, from the aliases the loader understands (the first is lerobot's own).
LAYOUTS = {
    "lerobot": {key: names[0] for key, names in ALIASES.items()},
    "physical-intelligence": {key: names[1] for key, names in ALIASES.items()},
}


def default_tiny_dataset_dir() -> Path:
    from ..fileio import cache_root

    return cache_root() / f"tiny-libero-v{VERSION}"


def features(layout: str = "lerobot", camera_size: tuple[int, int] = CAMERA_SIZE) -> dict:
    names = LAYOUTS[layout]
    camera = {"dtype": "video", "shape": (*camera_size, 3), "names": ["height", "width", "channels"]}
    return {
        names[IMAGE]: camera,
        names[IMAGE2]: dict(camera),
        names[STATE]: {"dtype": "float32", "shape": (8,), "names": None},
        names[ACTION]: {"dtype": "float32", "shape": (7,), "names": None},
    }


def record_episodes(seed: int = 0) -> Iterator[list[dict]]:
    """Episodes of frames {policy key: array, "task": text}, cameras as HWC uint8, from the simulator."""
    from ..libero import env as libero_env

    rng = np.random.default_rng(seed)
    env = task = None
    try:
        for suite, task_id, init_state in EPISODES:
            if task is None or (task.suite, task.task_id) != (suite, task_id):
                if env is not None:
                    env.close()
                task = libero_env.suite_tasks(suite, [task_id])[0]
                env = libero_env.make_env(task, CAMERA_SIZE)
            obs = env.reset_to(init_state)
            start = goal = None
            frames = []
            for t in range(FRAMES_PER_EPISODE):
                inputs = libero_env.policy_inputs([obs], task.language)
                state = inputs[STATE][0].numpy().astype(np.float32)
                if goal is None:
                    start = state[:3]
                    goal = start + rng.uniform(-0.08, 0.08, size=3)
                action = _scripted_action(state, goal, closing=t >= FRAMES_PER_EPISODE // 2, rng=rng)
                frames.append(
                    {
                        IMAGE: _to_uint8_hwc(inputs[IMAGE][0]),
                        IMAGE2: _to_uint8_hwc(inputs[IMAGE2][0]),
                        STATE: state,
                        ACTION: action,
                        "task": task.language,
                    }
                )
                obs = env.step(action)[0]
            yield frames
    finally:
        if env is not None:
            env.close()


def _scripted_action(state: np.ndarray, goal: np.ndarray, closing: bool, rng) -> np.ndarray:
    # Proportional move of the end effector (LIBERO's delta-EEF control, actions in [-1, 1]) plus noise.
    move = np.clip((goal - state[:3]) * 12.0 + rng.normal(0, 0.1, 3), -1, 1)
    turn = rng.normal(0, 0.05, 3)
    return np.concatenate([move, turn, [1.0 if closing else -1.0]]).astype(np.float32)


def _to_uint8_hwc(image) -> np.ndarray:
    return (image.permute(1, 2, 0).numpy() * 255).round().clip(0, 255).astype(np.uint8)


def read_episodes(root: Path) -> Iterator[list[dict]]:
    """The episodes of a dataset in any known layout, as frames under the policy's keys."""
    from lerobot.datasets import LeRobotDataset

    from .datasets import key_map, resolve_source

    source = resolve_source(str(root))
    ds = LeRobotDataset(source.repo_id, root=source.root, return_uint8=True)
    mapping = key_map(ds.meta.features, source.name)
    frames, episode = [], None
    for i in range(len(ds)):
        item = ds[i]
        if episode is not None and int(item["episode_index"]) != episode:
            yield frames
            frames = []
        episode = int(item["episode_index"])
        frame = {dst: item[src].numpy() for src, dst in mapping.items()}
        for key in (IMAGE, IMAGE2):
            frame[key] = frame[key].transpose(1, 2, 0)  # CHW as read -> HWC as written
        frame["task"] = item["task"]
        frames.append(frame)
    if frames:
        yield frames


def write_dataset(root: Path, episodes: Iterable[list[dict]], layout: str = "lerobot") -> Path:
    """Write episodes (frames under the policy's keys, cameras HWC uint8) as a LeRobot v3 video dataset at
    `root` in the given layout's names, whole or not at all."""
    from .writer import write_episodes

    if layout not in LAYOUTS:
        raise UserError(f"unknown dataset layout {layout!r} (choose from {', '.join(LAYOUTS)})")
    names = LAYOUTS[layout]
    renamed = ([{names.get(k, k): v for k, v in frame.items()} for frame in frames] for frames in episodes)
    return write_episodes(root, renamed, lambda frame: features(layout, tuple(frame[names[IMAGE]].shape[:2])), FPS)


def build_tiny_dataset(root: str | Path | None = None, layout: str = "lerobot") -> Path:
    """The tiny dataset at `root` (default: the cache), recorded if missing; other layouts copy the cached one."""
    root = Path(root).expanduser() if root is not None else default_tiny_dataset_dir()
    if (root / "meta" / "info.json").is_file():
        return root
    if layout != "lerobot":
        return write_dataset(root, read_episodes(build_tiny_dataset()), layout)
    # Processes sharing the cache (pytest-xdist workers, two commands on a fresh machine) take turns: the
    # first records while the others wait, rather than each recording a copy that all but one fail to move.
    root.parent.mkdir(parents=True, exist_ok=True)
    with open(root.parent / f".{root.name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
        if (root / "meta" / "info.json").is_file():
            return root
        return write_dataset(root, record_episodes(), layout)
