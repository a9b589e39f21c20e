"""Meta-World demonstrations recorded offline: each task's scripted expert (metaworld's own policy, which
lerobot's env carries as `expert_policy`) drives lerobot's `MetaworldEnv` in the real simulator, and its
successful episodes are written as a LeRobotDataset that `smva train --dataset` reads.

A frame is what the policy sees at a step and what the expert then did: lerobot's one camera
`observation.image` (the rendered corner2 view, optionally resized here, since lerobot's env renders 480x480
whatever it is told), `observation.state` (lerobot's 4-value `agent_pos`) and the 4-value `action`, with
lerobot's instruction as the task. The expert reads metaworld's raw 39-value state, not the policy's inputs.
An episode ends at the expert's first success (Meta-World's success, as lerobot-eval counts it) or at the
step cap; only successes are kept. `meta/smva_record.json` says how, and how many were kept of how many run.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..errors import ParamError, UserError, param
from ..libero.suites import did_you_mean
from .datasets import ACTION, STATE

IMAGE = "observation.image"  # lerobot's key for a one-camera env (preprocess_observation's)
RECORD_FILE = "smva_record.json"


@dataclasses.dataclass
class Tally:
    """Episodes run and kept, per task name."""

    run: dict[str, int] = dataclasses.field(default_factory=dict)
    kept: dict[str, int] = dataclasses.field(default_factory=dict)

    def add(self, task: str, success: bool) -> None:
        self.run[task] = self.run.get(task, 0) + 1
        self.kept[task] = self.kept.get(task, 0) + int(success)


def parse_tasks(spec: str):
    """`--tasks`: Meta-World task names (button-press-v3, the '-v3' optional) or suite names (all their
    tasks), comma-separated -> Tasks of their difficulty suite, so that `smva eval --suite` finds them."""
    from ..metaworld import suites

    out = []
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if suites.is_metaworld(item):
            out += suites.suite_tasks(item)
            continue
        name = item if item.endswith("-v3") else item + "-v3"
        known = suites.task_names(suites.MT50)
        if name not in known:
            raise UserError(f"unknown Meta-World task {item!r}{did_you_mean(name, known)}")
        suite = suites.PREFIX + suites.difficulty(name)
        out += suites.suite_tasks(suite, [suites.task_names(suite).index(name)])
    if not out:
        raise ParamError("tasks", "names no Meta-World task")
    return list({t.name: t for t in out}.values())


def episode_seed(seed: int, task_name: str, episode: int) -> int:
    """The scene seed of a task's episode: apart for every task and episode, fixed by --seed."""
    from ..metaworld.suites import MT50, task_names

    state = np.random.SeedSequence((seed, task_names(MT50).index(task_name), episode)).generate_state(1)
    return int(state[0])


def expert_episode(env, task, seed: int, max_steps: int, image_size: int | None) -> tuple[list[dict], bool]:
    """One episode of the task's expert from the scene of `seed`: its frames, and whether it succeeded."""
    obs = env.reset_to(0, seed=seed)
    frames = []
    for _ in range(max_steps):
        action = np.clip(env.expert_policy.get_action(env._env._get_obs()), -1.0, 1.0).astype(np.float32)
        frames.append(
            {
                IMAGE: _resized(obs["pixels"], image_size),
                STATE: np.asarray(obs["agent_pos"], dtype=np.float32),
                ACTION: action,
                "task": task.language,
            }
        )
        obs, _, terminated, truncated, info = env.step(action)
        if info["is_success"]:
            return frames, True
        if terminated or truncated:
            break
    return frames, False


def _resized(image: np.ndarray, size: int | None) -> np.ndarray:
    if size is None or image.shape[:2] == (size, size):
        return image
    import cv2

    return cv2.resize(image, (size, size), interpolation=cv2.INTER_AREA)  # area: no aliasing when shrinking


def expert_episodes(tasks, episodes: int, seed: int, max_steps: int, image_size: int | None, tally: Tally) -> Iterator:
    """The successful episodes of each task's expert, `episodes` tried per task; every try goes in `tally`."""
    from ..benchmarks import make_env

    for task in tasks:
        env = make_env(task, None)
        try:
            for e in range(episodes):
                frames, success = expert_episode(env, task, episode_seed(seed, task.name, e), max_steps, image_size)
                tally.add(task.name, success)
                if success:
                    yield frames
        finally:
            env.close()


def features(frame: dict) -> dict:
    camera = {"dtype": "video", "shape": frame[IMAGE].shape, "names": ["height", "width", "channels"]}
    vector = lambda key: {"dtype": "float32", "shape": frame[key].shape, "names": None}
    return {IMAGE: camera, STATE: vector(STATE), ACTION: vector(ACTION)}


def record(
    root: Path, tasks, episodes: int, seed: int = 0, max_steps: int | None = None, image_size: int | None = None
) -> Tally:
    """Record the experts' successful episodes of `tasks` at `root`; a UserError if none succeeds."""
    from ..metaworld.env import CAMERA, RENDERED_SIZE, fps
    from ..metaworld.suites import MAX_STEPS
    from .writer import write_episodes

    for name, value, least in (("episodes", episodes, 1), ("max_steps", max_steps, 1), ("image_size", image_size, 8)):
        if value is not None and value < least:
            raise UserError(f"{param(name)} must be at least {least} (got {value})")
    max_steps = max_steps or MAX_STEPS
    tally = Tally()
    try:
        write_episodes(root, expert_episodes(tasks, episodes, seed, max_steps, image_size, tally), features, fps())
    except UserError as exc:
        if str(exc) != "no episodes to write":
            raise
        ran = sum(tally.run.values())
        raise UserError(f"no expert episode succeeded in {max_steps} steps (0 kept of {ran})") from None
    note = {
        "benchmark": "metaworld",
        "tasks": [t.name for t in tasks],
        "seed": seed,
        "max_steps": max_steps,
        "camera": CAMERA,
        "rendered_size": list(RENDERED_SIZE),
        "stored_size": list(RENDERED_SIZE) if image_size is None else [image_size, image_size],
        "episodes_run": tally.run,
        "episodes_kept": tally.kept,
    }
    (Path(root).expanduser() / "meta" / RECORD_FILE).write_text(json.dumps(note, indent=2) + "\n", encoding="utf-8")
    return tally
