"""`smva robot import`: a lerobot-rollout episodic dataset's episodes as rollouts in smva's database.

lerobot-rollout records what the robot saw and did, not whether the task succeeded: an operator labels each
episode. Its meta/info.json holds the robot's type and the control rate; how the policy ran (sync or RTC,
the executed horizon, the measured call latency) is not recorded there, so the operator states it.
Each episode's suite is its task's (benchmarks.robot_suite), so two models' datasets pair task by task and
trial by trial under `smva stats --paired` and `--sequential`.
"""

from __future__ import annotations

import csv
import dataclasses
from pathlib import Path

from ..benchmarks import robot_suite
from ..errors import ParamError, UserError, param
from ..results.records import RolloutRecord


@dataclasses.dataclass(frozen=True)
class Episode:
    index: int
    task: str
    frames: int


@dataclasses.dataclass(frozen=True)
class RobotDataset:
    root: Path
    robot_type: str | None
    fps: int
    cameras: dict[str, str]  # dataset key -> "HxW"
    episodes: list[Episode]


@dataclasses.dataclass(frozen=True)
class Deployment:
    """How lerobot-rollout ran the policy: what its dataset does not record."""

    inference: str  # sync or rtc (lerobot-rollout's --inference.type)
    horizon: int  # actions executed per chunk: n_action_steps, or RTC's execution_horizon
    latency_ms: float | None  # the policy calls' measured latency (lerobot-rollout's log), if known
    device: str | None  # what computed the policy, e.g. "cuda (RTX 4090)"

    def __post_init__(self):  # checked before an operator is asked for any label
        if self.inference not in INFERENCES:
            raise ParamError("inference", f"must be sync or rtc, got {self.inference!r}")
        if self.horizon < 1:
            raise ParamError("horizon", f"must be >= 1, got {self.horizon}")


INFERENCES = ("sync", "rtc")


def read_dataset(root: Path) -> RobotDataset:
    """The episodes of a local LeRobotDataset, read with lerobot's own metadata reader."""
    from lerobot.datasets import LeRobotDatasetMetadata

    root = Path(root).expanduser()
    if not (root / "meta" / "info.json").is_file():
        raise UserError(f"no LeRobotDataset at {root} (meta/info.json missing)")
    meta = LeRobotDatasetMetadata(f"local/{root.name}", root=root)
    if meta.episodes is None:
        raise UserError(f"{root} holds no episode")
    episodes = []
    for row in meta.episodes:
        tasks = row["tasks"]
        if len(tasks) != 1:  # lerobot-rollout gives each episode its one --task
            raise UserError(f"{root}: episode {row['episode_index']} has {len(tasks)} tasks, not one")
        episodes.append(Episode(int(row["episode_index"]), tasks[0], int(row["length"])))
    cameras = {key: "x".join(map(str, meta.features[key]["shape"][:2])) for key in meta.camera_keys}
    return RobotDataset(root, meta.robot_type, int(meta.fps), cameras, sorted(episodes, key=lambda e: e.index))


def read_labels(path: Path, dataset: RobotDataset) -> dict[int, bool]:
    """An operator's CSV `episode,success` (success 0 or 1), one row per episode of the dataset."""
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except OSError as exc:
        raise UserError(f"cannot read {path}: {exc.strerror}") from None
    reader = csv.DictReader(text.splitlines())
    if not {"episode", "success"} <= set(reader.fieldnames or ()):
        raise UserError(f"{path}: the header must name episode and success")
    known = {e.index for e in dataset.episodes}
    labels: dict[int, bool] = {}
    for row in reader:
        where = f"{path}: line {reader.line_num}"
        episode, success = (row["episode"] or "").strip(), (row["success"] or "").strip()
        if not episode.isdigit() or int(episode) not in known:
            raise UserError(f"{where}: no episode {episode!r} in {dataset.root} (it has {_span(known)})")
        if success not in ("0", "1"):
            raise UserError(f"{where}: success must be 0 or 1, got {success!r}")
        if int(episode) in labels:
            raise UserError(f"{where}: episode {episode} labelled twice")
        labels[int(episode)] = success == "1"
    if missing := sorted(known - set(labels)):
        raise UserError(f"{path}: no label for episode(s) {', '.join(map(str, missing))}")
    return labels


def _span(indices) -> str:
    return f"episodes {min(indices)}-{max(indices)}" if indices else "no episode"


def trial_numbers(dataset: RobotDataset, first: int | None, trials: list[int] | None) -> dict[int, int]:
    """Episode -> trial: from `first` on, in episode order, or the given trials, one per episode."""
    if (first is None) == (trials is None):
        raise UserError(f"give {param('trial', 'K')} (the first episode's trial) or {param('trials')}, one per episode")
    n = len(dataset.episodes)
    if trials is None:
        trials = list(range(first, first + n))
    if len(trials) != n or len(set(trials)) != n or min(trials) < 0:
        raise ParamError("trials", f"needs {n} distinct trial numbers >= 0 (one per episode), got {len(trials)}")
    return {e.index: t for e, t in zip(dataset.episodes, trials)}


def robot_protocol(dataset: RobotDataset, run: Deployment) -> dict:
    """The protocol of a robot's rollouts: its type, rate, cameras and inference. The simulator's fields are
    unset (versions too: the robot's machine is not this one); the two models of an A/B share it."""
    from ..results.protocols import PROTOCOL_FIELDS

    robot = {"type": dataset.robot_type, "fps": dataset.fps, "cameras": dataset.cameras, "inference": run.inference}
    return dict.fromkeys(PROTOCOL_FIELDS) | {"device": run.device, "robot": robot}


def rollout_records(
    dataset: RobotDataset, model: str, seed: int, trials: dict[int, int], labels: dict[int, bool], run: Deployment
) -> list[RolloutRecord]:
    """The episodes as rollouts. A robot's delay is not set but measured, and differs between the models
    compared: every rollout's key has delay 0 (the pairs match), the measured latency is the rollout's own."""
    return [
        RolloutRecord(
            model=model,
            seed=seed,
            suite=robot_suite(e.task),
            task_id=0,
            horizon=run.horizon,
            trial=trials[e.index],
            success=labels[e.index],
            task_name=e.task,
            instruction=e.task,
            steps=e.frames,
            wall_seconds=e.frames / dataset.fps,
            execution=run.inference,
            latency_ms_p50=run.latency_ms,
        )
        for e in dataset.episodes
    ]


def store_rollouts(store, records: list[RolloutRecord], protocol: dict, source: Path) -> int:
    """Every record in one transaction under the protocol; a key already stored refuses them all."""
    if clash := sorted(store.existing_keys(r.key for r in records)):
        model, seed, suite, _, _, _, _, trial = clash[0]
        raise UserError(
            f"{source}: {model} seed {seed} trial {trial} of {suite} is already in the database, nothing imported"
        )
    # Keyed by a placeholder id: add_records finds or creates the protocol inside the rollouts' transaction.
    records = [dataclasses.replace(r, protocol_id=1) for r in records]
    return store.add_records(records, protocols={1: protocol})
