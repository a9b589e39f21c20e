"""LeRobot datasets (LIBERO's demonstrations, or any robot's), mapped onto the policy's inputs.

A dataset is named by a local directory (a LeRobot v3 dataset root) or a hub id with a revision.
A dataset that names LIBERO's cameras is read as LIBERO. The three public forms of the same 1,693
episodes differ only in feature names: `lerobot/libero` (MP4) and `HuggingFaceVLA/libero` (images)
already use the policy's keys; `physical-intelligence/libero` uses image, wrist_image, state, actions.
Whatever the form, items come out with the policy's keys (two cameras, 8-dim state, 7-dim action
window, task text), the normalization statistics are renamed the same way, and the policy keeps
`experts.make_config`'s LIBERO features.

Any other dataset (a real arm's, recorded by lerobot-record or lerobot-rollout) keeps its own keys: the
policy's features are the dataset's, as lerobot's `dataset_to_policy_features` reads them (its cameras,
however many and whatever their size; `observation.state` and `action` of any width).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from ..errors import UserError

IMAGE, IMAGE2 = "observation.images.image", "observation.images.image2"
STATE, ACTION = "observation.state", "action"

# For each policy key: the names it has in the known dataset forms, and the shape it must have
# (None: any; cameras are resized by SmolVLA's own preprocessing).
ALIASES: dict[str, tuple[str, ...]] = {
    IMAGE: (IMAGE, "image"),
    IMAGE2: (IMAGE2, "wrist_image"),
    STATE: (STATE, "state"),
    ACTION: (ACTION, "actions"),
}
SHAPES: dict[str, tuple[int, ...] | None] = {IMAGE: None, IMAGE2: None, STATE: (8,), ACTION: (7,)}
PAD_SUFFIX = "_is_pad"


@dataclasses.dataclass(frozen=True)
class DatasetSource:
    """Where a dataset comes from: a local root, or a hub id at a revision."""

    repo_id: str
    root: Path | None = None
    revision: str | None = None

    @property
    def name(self) -> str:
        """What the run records as its dataset."""
        return str(self.root) if self.root is not None else self.repo_id


def resolve_source(spec: str, revision: str | None = None) -> DatasetSource:
    """A directory that exists is a local root; `owner/name` is a hub id; anything else is refused."""
    path = Path(spec).expanduser()
    if path.is_dir():
        return DatasetSource(repo_id=f"local/{path.resolve().name}", root=path.resolve(), revision=revision)
    looks_like_hub_id = spec.count("/") == 1 and not spec.startswith((".", "/", "~")) and not spec.endswith("/")
    if not looks_like_hub_id:
        raise UserError(f"dataset directory {spec} does not exist")
    return DatasetSource(repo_id=spec, revision=revision)


def open_metadata(source: DatasetSource):
    """The dataset's LeRobot metadata; a missing or unreadable dataset is a UserError."""
    from lerobot.datasets import LeRobotDatasetMetadata

    from ..hub import hub_problem

    if source.root is not None and not (source.root / "meta" / "info.json").is_file():
        raise UserError(f"{source.root} is not a LeRobot dataset (no meta/info.json)")
    problem = hub_problem() if source.root is None else None
    try:
        return LeRobotDatasetMetadata(source.repo_id, root=source.root, revision=source.revision)
    except Exception as exc:  # hub errors, offline mode, version mismatches: all end the same way
        where = source.root or f"{source.repo_id} (revision {source.revision or 'default'})"
        if problem and isinstance(exc, OSError):  # offline: the library would only say offline mode is on
            raise UserError(
                f"cannot open dataset {where}: not in the local cache, and {problem}: pass a local dataset directory"
            ) from None
        raise UserError(f"cannot open dataset {where}: {type(exc).__name__}: {exc}".replace("\n", " ")) from None


def is_libero(features: dict) -> bool:
    """Whether a dataset names one of LIBERO's cameras (in either hub form): then it is read as LIBERO."""
    return any(alias in features for key in (IMAGE, IMAGE2) for alias in ALIASES[key])


def key_map(features: dict, name: str) -> dict[str, str]:
    """{dataset key: policy key}; a missing or misshapen feature is a UserError naming it."""
    if not is_libero(features):
        return {key: key for key in own_features(features, name)}
    mapping = {}
    for policy_key, aliases in ALIASES.items():
        found = next((a for a in aliases if a in features), None)
        if found is None:
            others = ", ".join(repr(a) for a in aliases[1:])
            raise UserError(f"dataset {name} has no {policy_key!r} feature (nor {others})")
        shape, want = tuple(features[found]["shape"]), SHAPES[policy_key]
        if want is not None and shape != want:
            raise UserError(f"dataset {name}: feature {found!r} has shape {shape}, the policy needs {want}")
        if want is None and features[found]["dtype"] not in ("video", "image"):
            raise UserError(f"dataset {name}: feature {found!r} is not a camera ({features[found]['dtype']})")
        mapping[found] = policy_key
    return mapping


def own_features(features: dict, name: str) -> dict:
    """The policy features of a dataset that is not LIBERO's, by lerobot's `dataset_to_policy_features`:
    its cameras, `observation.state` and `action` (SmolVLA reads no other key); a UserError without them."""
    from lerobot.configs import FeatureType
    from lerobot.utils.feature_utils import dataset_to_policy_features

    try:
        found = dataset_to_policy_features(features)
    except (ValueError, KeyError, TypeError) as exc:
        raise UserError(f"dataset {name}: {exc}") from None
    cameras = {k: f for k, f in found.items() if f.type is FeatureType.VISUAL}
    if not cameras:
        raise UserError(f"dataset {name} has no camera feature (dtype video or image)")
    for key in (STATE, ACTION):
        if key not in found or len(found[key].shape) != 1:
            raise UserError(f"dataset {name} has no {key!r} feature of one dimension")
    return {**cameras, STATE: found[STATE], ACTION: found[ACTION]}


def config_features(features: dict, name: str) -> dict:
    """The policy config's feature fields for a dataset: none for LIBERO's (make_config's own, unchanged),
    else its input_features and output_features."""
    if is_libero(features):
        return {}
    own = own_features(features, name)
    return {
        "input_features": {k: f for k, f in own.items() if k != ACTION},
        "output_features": {ACTION: own[ACTION]},
    }


def delta_timestamps(mapping: dict[str, str], config, fps: int) -> dict[str, list[float]]:
    """Per dataset key, the time offsets the policy reads (a chunk_size window of actions), from its config."""
    out = {}
    for src, dst in mapping.items():
        indices = config.action_delta_indices if dst == ACTION else config.observation_delta_indices
        if indices is not None:
            out[src] = [i / fps for i in indices]
    return out


def dataset_revision(source: DatasetSource, meta) -> str | None:
    """The revision to record: a hub snapshot's commit when known, else the requested revision."""
    if source.root is not None:
        return source.revision
    if meta.root.parent.name == "snapshots":  # huggingface_hub cache layout: .../snapshots/<commit>
        return meta.root.name
    return meta.revision


class PolicyView(torch.utils.data.Dataset):
    """A LeRobotDataset whose items carry the policy's keys (and only what training reads)."""

    def __init__(self, dataset, mapping: dict[str, str]):
        self.dataset = dataset
        self.rename = {**mapping, **{s + PAD_SUFFIX: d + PAD_SUFFIX for s, d in mapping.items()}}

    def __len__(self) -> int:
        return len(self.dataset)

    def __getitem__(self, idx: int) -> dict:
        item = self.dataset[idx]
        out = {dst: item[src] for src, dst in self.rename.items() if src in item}
        out["task"] = item["task"]
        return out


@dataclasses.dataclass
class TrainingData:
    source: DatasetSource
    revision: str | None
    dataset: PolicyView
    stats: dict  # normalization statistics under the policy's keys
    episode_from: list[int]
    episode_to: list[int]

    @property
    def num_frames(self) -> int:
        return len(self.dataset)


def check_dataset(source: DatasetSource):
    """Open the metadata and check the features: fails fast, before anything is written."""
    meta = open_metadata(source)
    return meta, key_map(meta.features, source.name)


def open_training_data(source: DatasetSource, config, video_backend: str | None = None) -> TrainingData:
    """The dataset ready for training: policy keys, action windows of the config's chunk size, stats."""
    from lerobot.datasets import LeRobotDataset

    meta, mapping = check_dataset(source)
    dataset = LeRobotDataset(
        source.repo_id,
        root=source.root,
        revision=source.revision,
        delta_timestamps=delta_timestamps(mapping, config, meta.fps),
        video_backend=video_backend,
        return_uint8=True,  # uint8 crosses worker pipes 4x cheaper
    )
    stats = {mapping[k]: v for k, v in (dataset.meta.stats or {}).items() if k in mapping}
    missing = [k for k in (STATE, ACTION) if k not in stats]
    if missing:
        raise UserError(f"dataset {source.name} has no normalization statistics for {', '.join(missing)}")
    episodes = dataset.meta.episodes
    return TrainingData(
        source=source,
        revision=dataset_revision(source, dataset.meta),
        dataset=PolicyView(dataset, mapping),
        stats=stats,
        episode_from=list(episodes["dataset_from_index"]),
        episode_to=list(episodes["dataset_to_index"]),
    )


def forget_inherited_decoders() -> None:
    """For forked DataLoader workers: torchcodec decoders opened by the parent share file offsets with
    the worker and break its reads, so each worker opens its own."""
    from lerobot.datasets import video_utils

    video_utils._default_decoder_cache.clear()
