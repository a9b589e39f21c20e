"""Checkpoints of either expert in lerobot's pretrained_model layout, plus smva_run.json and a copy of the
VLM's config and tokenizer so that a checkpoint loads offline."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from ..errors import UserError
from ..policies.smolmamba.configuration_smolmamba import BACKBONE_SUBDIR, use_checkpoint_vlm
from .factory import label_of, quiet
from .pi import family_of

RUN_INFO_FILE = "smva_run.json"
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


def resolve_checkpoint(path: str | os.PathLike) -> Path:
    """A pretrained_model dir itself, or a training output dir / checkpoint dir that contains one."""
    p = Path(path).expanduser()
    for cand in (p, p / "pretrained_model", p / "checkpoints" / "last" / "pretrained_model"):
        if (cand / "config.json").is_file() and (cand / "model.safetensors").is_file():
            return cand
    if not p.exists():
        raise UserError(f"checkpoint {p} does not exist")
    raise UserError(
        f"no checkpoint in {p}: expected config.json + model.safetensors there, in pretrained_model/, "
        "or in checkpoints/last/pretrained_model/"
    )


def save_pretrained(directory, policy, preprocessor, postprocessor, run_info: dict | None = None) -> Path:
    """Write a lerobot pretrained_model dir: policy, both processors, the VLM's config/tokenizer, smva_run.json."""
    from ..fileio import atomic_text

    d = Path(directory).expanduser()
    d.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(d)
    preprocessor.save_pretrained(d)
    postprocessor.save_pretrained(d)
    info = dict(run_info or {})
    info.setdefault("family", family_of(policy.config))
    if info["family"] == "smolvla":  # pi's backbone is built from its config alone (pimamba.tiny or lerobot's)
        vwe = policy.model.vlm_with_expert
        backbone = d / BACKBONE_SUBDIR
        backbone.mkdir(exist_ok=True)
        vwe.config.save_pretrained(backbone)
        vwe.processor.save_pretrained(backbone)
        info.setdefault("vlm_model_name", policy.config.vlm_model_name)
    info.setdefault("mixer", policy.config.temporal_mixer)
    info.setdefault("label", label_of(policy.config))
    with atomic_text(d / RUN_INFO_FILE) as f:
        json.dump(info, f, indent=2, sort_keys=True, default=str)
        f.write("\n")
    return d


def read_run_info(directory) -> dict:
    """smva_run.json of a checkpoint ({} when absent)."""
    f = resolve_checkpoint(directory) / RUN_INFO_FILE
    if not f.is_file():
        return {}
    try:
        return json.loads(f.read_text())
    except (OSError, ValueError) as exc:
        raise UserError(f"unreadable {f}: {exc}") from None


@dataclasses.dataclass(frozen=True)
class Checkpoint:
    """What a checkpoint says about itself before its weights are loaded: the run it belongs to and the
    shapes an evaluation needs."""

    path: Path
    label: str
    seed: int
    mixer: str | None
    chunk_size: int
    camera_size: tuple[int, int]  # (height, width) of the policy's camera inputs
    max_action_dim: int = 32  # the sampler noise is (chunk_size, max_action_dim); lerobot's default
    family: str = "smolvla"  # smolvla, pi0 or pi05 (experts.pi): part of the model's identity


def inspect_checkpoint(path: str | os.PathLike) -> Checkpoint:
    """Read a checkpoint's smva_run.json and config.json (no weights, no lerobot import); UserError if unusable.

    The label falls back to the one of the mixer (B0 / M1); the training seed must be recorded."""
    ckpt = resolve_checkpoint(path)
    info = read_run_info(ckpt)
    try:
        config = json.loads((ckpt / "config.json").read_text())
        chunk_size, max_action_dim = int(config["chunk_size"]), int(config["max_action_dim"])
        # A camera by its type: Meta-World's is lerobot's `observation.image`, LIBERO's `observation.images.*`.
        image = next(f for f in config["input_features"].values() if f["type"] == "VISUAL")
        camera_size = (int(image["shape"][1]), int(image["shape"][2]))
    except (OSError, ValueError, KeyError, TypeError, StopIteration, IndexError) as exc:
        raise UserError(f"unreadable checkpoint config {ckpt / 'config.json'}: {type(exc).__name__}: {exc}") from None
    mixer = info.get("mixer") or config.get("temporal_mixer")
    label = info.get("label") or (label_of(mixer) if mixer else None)
    if label is None or "seed" not in info:
        raise UserError(f"{ckpt / RUN_INFO_FILE} must name the model label and training seed")
    family = info.get("family") or family_of(config.get("type"))
    return Checkpoint(
        ckpt.resolve(), str(label), int(info["seed"]), mixer, chunk_size, camera_size, max_action_dim, family
    )


def checkpoint_param_counts(directory) -> dict:
    """experts.param_counts of a checkpoint's policy, built on the meta device from its config (no weights)."""
    from .factory import make_policy
    from .params import param_counts

    return param_counts(make_policy(_policy_config(resolve_checkpoint(directory), "cpu"), device="meta"))


def load_pretrained(directory, device: str = "cpu"):
    """(policy, preprocessor, postprocessor, run_info) from a checkpoint written by `save_pretrained`.

    The VLM weights come from the checkpoint itself (never re-downloaded); its config/tokenizer come from
    the original `vlm_model_name` when available, else from the copy kept in the checkpoint.
    """
    ckpt = resolve_checkpoint(directory)
    try:
        return _load(ckpt, device)
    except UserError:
        raise
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"cannot load checkpoint {ckpt}: {type(exc).__name__}: {msg}") from exc


def _policy_config(ckpt: Path, device: str):
    """The checkpoint's SmolMambaConfig, its VLM resolved offline, set to build without the VLM's weights."""
    from lerobot.configs import PreTrainedConfig

    from ..policies.smolmamba import SmolMambaConfig

    with quiet():
        config = PreTrainedConfig.from_pretrained(ckpt)
    if family_of(config) != "smolvla":
        config.device = device
        return config
    if not isinstance(config, SmolMambaConfig):
        raise UserError(f"{ckpt} holds a {getattr(config, 'type', type(config).__name__)!r} policy, not smolmamba")
    try:
        use_checkpoint_vlm(config, ckpt)
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    config.device = device
    return config


def _load(ckpt: Path, device: str):
    from lerobot.policies.factory import make_pre_post_processors

    from ..policies.smolmamba import SmolMambaPolicy
    from .factory import make_policy
    from .tiny_backbone import build_tiny_backbone

    run_info = read_run_info(ckpt)
    config = _policy_config(ckpt, device)
    pi = family_of(config) != "smolvla"
    # The tokenizer: the VLM's (SmolVLA), the tiny backbone's (tiny pi), lerobot's saved name (pi).
    tokenizer = (str(build_tiny_backbone()) if config.size == "tiny" else None) if pi else config.vlm_model_name
    with quiet():
        policy = make_policy(config, "cpu") if pi else SmolMambaPolicy(config)
    model_file = ckpt / "model.safetensors"
    # Match each tensor's dtype to the saved one (e.g. a bf16 VLM), so loaded numerics equal trained ones.
    _match_dtypes(policy, saved_dtypes(ckpt))
    SmolMambaPolicy._load_as_safetensor(policy, str(model_file), device, strict=True)
    policy.to(device)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config,
        pretrained_path=str(ckpt),
        preprocessor_overrides={
            "device_processor": {"device": device},
            **({"tokenizer_processor": {"tokenizer_name": tokenizer}} if tokenizer else {}),
        },
        postprocessor_overrides={},
    )
    return policy, preprocessor, postprocessor, run_info


_SAFETENSORS_DTYPES = {"F32": "float32", "F16": "float16", "BF16": "bfloat16", "F64": "float64"}


def saved_dtypes(ckpt: Path) -> dict[str, str]:
    """Tensor name -> torch dtype name of each floating tensor in model.safetensors (header only)."""
    from safetensors import safe_open

    with safe_open(str(ckpt / "model.safetensors"), framework="pt") as f:
        saved = {k: f.get_slice(k).get_dtype() for k in f.keys()}
    return {k: _SAFETENSORS_DTYPES[v] for k, v in saved.items() if v in _SAFETENSORS_DTYPES}


def _match_dtypes(policy, saved: dict[str, str]) -> None:
    import torch

    for name, t in [*policy.named_parameters(), *policy.named_buffers()]:
        want = saved.get(name)
        if want is not None and t.is_floating_point() and str(t.dtype) != f"torch.{want}":
            t.data = t.data.to(getattr(torch, want))
