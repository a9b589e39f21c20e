"""The two action experts of the study, as one API: configs, policies, processors, checkpoints, counts.

B0 = lerobot's SmolVLA unchanged (temporal_mixer "attention"); M1 = its 8 expert self-attention decoder
layers replaced by pre-norm residual Mamba-1 blocks (temporal_mixer "mamba"). Presets:

- "paper": SmolVLA's defaults on SmolVLM2-500M-Video-Instruct with its pretrained weights (hub id or a
  local copy passed as `vlm`);
- "paper-arch": the same architecture built offline from `presets/smolvlm2_500m.json` with random VLM
  weights and a stand-in tokenizer (parameter counts on the meta device, benchmarks);
- "tiny": a tiny random SmolVLM (`tiny_backbone`) for tests and CPU smoke runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from pathlib import Path
from typing import Any

from .errors import UserError

PAPER_VLM = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"
PRESETS = ("paper", "paper-arch", "tiny")
LABELS = {"attention": "B0", "mamba": "M1"}
_MIXER_ALIASES = {"attention": "attention", "mamba": "mamba", "b0": "attention", "m1": "mamba"}

RUN_INFO_FILE = "smva_run.json"
BACKBONE_SUBDIR = "vlm_backbone"  # the VLM's config, processor and tokenizer (no weights), for offline loads
PREPROCESSOR_FILE = "policy_preprocessor.json"
POSTPROCESSOR_FILE = "policy_postprocessor.json"


def _features():
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {
        "observation.images.image": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 256, 256)),
        "observation.images.image2": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 256, 256)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(8,)),
    }
    outputs = {"action": PolicyFeature(type=FeatureType.ACTION, shape=(7,))}
    return inputs, outputs


# LIBERO's LeRobot datasets as policy features, flat like lerobot's `dataset_to_policy_features`:
# two 256x256 cameras and the 8-dim state in, the 7-dim action out. make_config uses fresh copies.
LIBERO_INPUT_FEATURES, LIBERO_OUTPUT_FEATURES = _features()
LIBERO_FEATURES = {**LIBERO_INPUT_FEATURES, **LIBERO_OUTPUT_FEATURES}


def mixer_name(mixer: str) -> str:
    """'attention' | 'mamba' (also accepts the labels 'B0' / 'M1'); anything else is a UserError."""
    key = str(mixer).strip().lower()
    if key not in _MIXER_ALIASES:
        raise UserError(f"unknown mixer {mixer!r} (choose attention/B0 or mamba/M1)")
    return _MIXER_ALIASES[key]


def label_of(config_or_mixer) -> str:
    """'B0' or 'M1' for a config or mixer name."""
    mixer = getattr(config_or_mixer, "temporal_mixer", config_or_mixer)
    return LABELS[mixer_name(mixer)]


def make_config(mixer: str, preset: str = "paper", vlm: str | None = None, **overrides):
    """A `SmolMambaConfig` for mixer "attention" (B0) or "mamba" (M1) at a preset, with field overrides."""
    from .policies.smolmamba import SmolMambaConfig

    mixer = mixer_name(mixer)
    if preset == "paper":
        base = {"vlm_model_name": str(vlm) if vlm else PAPER_VLM, "load_vlm_weights": True}
    elif preset == "paper-arch":
        from .tiny_backbone import build_paper_arch_backbone

        base = {"vlm_model_name": str(vlm or build_paper_arch_backbone()), "load_vlm_weights": False}
    elif preset == "tiny":
        from .tiny_backbone import build_tiny_backbone

        base = {
            "vlm_model_name": str(vlm or build_tiny_backbone()),
            "load_vlm_weights": False,
            "resize_imgs_with_padding": (64, 64),
            "tokenizer_max_length": 32,
        }
    else:
        raise UserError(f"unknown preset {preset!r} (choose from {', '.join(PRESETS)})")
    inputs, outputs = _features()
    kwargs: dict[str, Any] = {
        "temporal_mixer": mixer,
        "chunk_size": 50,
        "n_action_steps": 50,
        "input_features": inputs,
        "output_features": outputs,
        **base,
    }
    names = {f.name for f in dataclasses.fields(SmolMambaConfig)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise UserError(f"unknown config field(s): {', '.join(unknown)}")
    kwargs.update(overrides)
    if "temporal_mixer" in overrides:
        kwargs["temporal_mixer"] = mixer_name(overrides["temporal_mixer"])
    try:
        return SmolMambaConfig(**kwargs)
    except (ValueError, NotImplementedError) as exc:
        raise UserError(f"invalid config: {exc}") from None


def make_policy(config, device: str | None = None):
    """Build a `SmolMambaPolicy` from a config; device "meta" builds it without allocating weights.

    Other devices default to `config.device`. The VLM is downloaded/loaded only if
    `config.load_vlm_weights` is true (not allowed on the meta device).
    """
    import torch

    from .policies.smolmamba import SmolMambaPolicy

    if device == "meta":
        if config.load_vlm_weights:
            raise UserError("cannot load VLM weights on the meta device: use load_vlm_weights=False")
        with torch.device("meta"), _quiet():
            return SmolMambaPolicy(config)
    with _quiet():
        policy = SmolMambaPolicy(config)
    target = device or config.device
    return policy.to(target) if target else policy


def make_processors(config, dataset_stats: dict | None = None):
    """(preprocessor, postprocessor) from lerobot's SmolVLA factory (normalize, tokenize, device moves)."""
    from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors

    return make_smolvla_pre_post_processors(config, dataset_stats)


# --------------------------------------------------------------------------------------------- checkpoints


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
    from .fileio import atomic_text

    d = Path(directory).expanduser()
    d.mkdir(parents=True, exist_ok=True)
    policy.save_pretrained(d)
    preprocessor.save_pretrained(d)
    postprocessor.save_pretrained(d)
    vwe = policy.model.vlm_with_expert
    backbone = d / BACKBONE_SUBDIR
    backbone.mkdir(exist_ok=True)
    vwe.config.save_pretrained(backbone)
    vwe.processor.save_pretrained(backbone)
    info = dict(run_info or {})
    info.setdefault("mixer", policy.config.temporal_mixer)
    info.setdefault("label", label_of(policy.config))
    info.setdefault("vlm_model_name", policy.config.vlm_model_name)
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


def _vlm_available(name: str) -> bool:
    if Path(name).expanduser().is_dir():
        return (Path(name).expanduser() / "config.json").is_file()
    if name.startswith((".", "/", "~")):
        return False
    try:  # a hub id: usable only if it is in the local cache (or the hub is reachable)
        from transformers import AutoConfig

        with _quiet():
            AutoConfig.from_pretrained(name)
        return True
    except Exception:
        return False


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


def _load(ckpt: Path, device: str):
    from lerobot.configs import PreTrainedConfig
    from lerobot.policies.factory import make_pre_post_processors
    from safetensors import safe_open

    from .policies.smolmamba import SmolMambaConfig, SmolMambaPolicy

    run_info = read_run_info(ckpt)
    with _quiet():
        config = PreTrainedConfig.from_pretrained(ckpt)
    if not isinstance(config, SmolMambaConfig):
        raise UserError(f"{ckpt} holds a {getattr(config, 'type', type(config).__name__)!r} policy, not smolmamba")
    vlm = config.vlm_model_name
    if not _vlm_available(vlm):
        copy = ckpt / BACKBONE_SUBDIR
        if not (copy / "config.json").is_file():
            raise UserError(f"VLM {vlm!r} of checkpoint {ckpt} is not available offline and no copy is kept")
        vlm = str(copy)
    config.vlm_model_name = vlm
    config.load_vlm_weights = False  # the weights are in model.safetensors
    config.device = device
    with _quiet():
        policy = SmolMambaPolicy(config)
    model_file = ckpt / "model.safetensors"
    # Match each tensor's dtype to the saved one (e.g. a bf16 VLM), so loaded numerics equal trained ones.
    with safe_open(str(model_file), framework="pt") as f:
        saved = {k: f.get_slice(k).get_dtype() for k in f.keys()}
    _match_dtypes(policy, saved)
    SmolMambaPolicy._load_as_safetensor(policy, str(model_file), device, strict=True)
    policy.to(device)
    policy.eval()
    preprocessor, postprocessor = make_pre_post_processors(
        config,
        pretrained_path=str(ckpt),
        preprocessor_overrides={"device_processor": {"device": device}, "tokenizer_processor": {"tokenizer_name": vlm}},
        postprocessor_overrides={},
    )
    return policy, preprocessor, postprocessor, run_info


_SAFETENSORS_DTYPES = {"F32": "float32", "F16": "float16", "BF16": "bfloat16", "F64": "float64"}


def _match_dtypes(policy, saved: dict[str, str]) -> None:
    import torch

    for name, t in [*policy.named_parameters(), *policy.named_buffers()]:
        want = _SAFETENSORS_DTYPES.get(saved.get(name, ""))
        if want is not None and t.is_floating_point() and str(t.dtype) != f"torch.{want}":
            t.data = t.data.to(getattr(torch, want))


# ------------------------------------------------------------------------------------------ param counts


def param_counts(policy) -> dict:
    """Trainable and total parameters of a policy, overall and per component.

    {"trainable", "total", "components": {name: {"trainable", "total", "layers"}}} with components
    vlm, self_attn, mamba, cross_attn (expert decoder layers by kind), expert_norm, projections; their
    totals sum to the overall total (shared tensors counted once).
    """
    from .policies.smolmamba import MambaMixerLayer

    model = policy.model
    vwe = model.vlm_with_expert
    n = vwe.self_attn_every_n_layers
    cross = "cross" in vwe.attention_mode
    groups: dict[str, list] = {k: [] for k in ("vlm", "self_attn", "mamba", "cross_attn", "expert_norm", "projections")}
    groups["vlm"].append(vwe.vlm)
    for k, layer in enumerate(vwe.lm_expert.layers):
        if isinstance(layer, MambaMixerLayer):
            groups["mamba"].append(layer)
        elif cross and n > 0 and k % n != 0:
            groups["cross_attn"].append(layer)
        else:
            groups["self_attn"].append(layer)
    groups["expert_norm"].append(vwe.lm_expert)  # whatever of lm_expert is not a layer (the final norm)
    for name in ("state_proj", "action_in_proj", "action_out_proj", "action_time_mlp_in", "action_time_mlp_out"):
        groups["projections"].append(getattr(model, name))

    seen: set[int] = set()
    comps: dict[str, dict] = {}
    # Layers first, so that the lm_expert catch-all only counts what is left.
    for key in ("vlm", "self_attn", "mamba", "cross_attn", "projections", "expert_norm"):
        tr = tot = 0
        for module in groups[key]:
            for p in module.parameters():
                if id(p) in seen:
                    continue
                seen.add(id(p))
                tot += p.numel()
                tr += p.numel() if p.requires_grad else 0
        comps[key] = {"trainable": tr, "total": tot}
        if key in ("self_attn", "mamba", "cross_attn"):
            comps[key]["layers"] = len(groups[key])
    rest_tr = rest_tot = 0
    for p in policy.parameters():
        if id(p) not in seen:
            seen.add(id(p))
            rest_tot += p.numel()
            rest_tr += p.numel() if p.requires_grad else 0
    if rest_tot:
        comps["other"] = {"trainable": rest_tr, "total": rest_tot}
    ordered = {k: comps[k] for k in ("vlm", "self_attn", "mamba", "cross_attn", "expert_norm", "projections", "other")
               if k in comps}
    return {
        "trainable": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "total": sum(p.numel() for p in policy.parameters()),
        "components": ordered,
    }


def _quiet():
    """Silence lerobot's prints ("Reducing the number of VLM layers ...") unless SMVA_VERBOSE is set."""
    import io

    if os.environ.get("SMVA_VERBOSE"):
        return contextlib.nullcontext()
    return contextlib.redirect_stdout(io.StringIO())
