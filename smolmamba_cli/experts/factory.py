"""The action experts of the study: configs, policies and processors.

B0 = lerobot's SmolVLA unchanged (temporal_mixer "attention"); M1 = its 8 expert self-attention decoder
layers replaced by pre-norm residual Mamba-1 blocks (temporal_mixer "mamba"); every other mixer of the
registry (policies/smolmamba/mixers) replaces them the same way. Presets:

- "paper": SmolVLA's defaults on SmolVLM2-500M-Video-Instruct with its pretrained weights (hub id or a
  local copy passed as `vlm`);
- "paper-arch": the same architecture built offline from `presets/smolvlm2_500m.json` with random VLM
  weights and a stand-in tokenizer (parameter counts on the meta device, benchmarks);
- "tiny": a tiny random SmolVLM (`tiny_backbone`) for tests and CPU smoke runs.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from typing import Any

from ..errors import UserError
from ..policies.smolmamba.mixers import BROKEN, SPECS

PAPER_VLM = "HuggingFaceTB/SmolVLM2-500M-Video-Instruct"
PRESETS = ("paper", "paper-arch", "tiny")
# Each mixer's default model label (B0, M1, GRU, ...); a mixer is named by its name or its label.
LABELS = {name: spec.label for name, spec in SPECS.items()}
_MIXER_ALIASES = {**{name: name for name in SPECS}, **{spec.label.lower(): name for name, spec in SPECS.items()}}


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
    """A registered mixer's name from its name or label ('B0' -> 'attention'); anything else is a UserError."""
    key = str(mixer).strip().lower()
    if key in BROKEN:  # a package's mixer that did not load: say why, not that it is unknown
        raise UserError(f"mixer {key!r} did not load: {BROKEN[key]}")
    if key not in _MIXER_ALIASES:
        choices = ", ".join(
            name if spec.label.lower() == name else f"{name}/{spec.label}" for name, spec in SPECS.items()
        )
        raise UserError(f"unknown mixer {mixer!r} (choose {choices})")
    return _MIXER_ALIASES[key]


def label_of(config_or_mixer) -> str:
    """The default label (B0, M1, GRU, ...; PI05, PI05-causal+M1, ... for pi) of a config or mixer name."""
    from .pi import family_of, pi_label

    if family_of(config_or_mixer) != "smolvla":
        return pi_label(config_or_mixer)
    mixer = getattr(config_or_mixer, "temporal_mixer", config_or_mixer)
    return LABELS[mixer_name(mixer)]


def make_config(mixer: str, preset: str = "paper", vlm: str | None = None, policy: str = "smolvla", **overrides):
    """A `SmolMambaConfig` for a registered mixer ("attention": B0, "mamba": M1, ...) at a preset, with field
    overrides (a mixer's width options among them); policy "pi0" / "pi05" gives the pi family's (experts.pi)."""
    from ..policies.smolmamba import SmolMambaConfig
    from .pi import PI_FAMILIES, make_pi_config

    if policy in PI_FAMILIES:
        return make_pi_config(policy, mixer_name(mixer), preset, _features(), **overrides)
    if policy != "smolvla":
        raise UserError(f"unknown policy {policy!r} (choose smolvla, {', '.join(PI_FAMILIES)})")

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

    from ..policies.smolmamba import SmolMambaPolicy
    from .pi import family_of, make_pi_policy

    if family_of(config) != "smolvla":
        return make_pi_policy(config, device)
    if device == "meta":
        if config.load_vlm_weights:
            raise UserError("cannot load VLM weights on the meta device: use load_vlm_weights=False")
        with torch.device("meta"), quiet():
            return SmolMambaPolicy(config)
    with quiet():
        policy = SmolMambaPolicy(config)
    target = device or config.device
    return policy.to(target) if target else policy


def make_processors(config, dataset_stats: dict | None = None):
    """(preprocessor, postprocessor): SmolVLA's (normalize, tokenize, device moves), as lerobot builds them."""
    from ..policies.smolmamba import make_smolmamba_pre_post_processors
    from .pi import family_of, make_pi_processors

    if family_of(config) != "smolvla":
        return make_pi_processors(config, dataset_stats)
    return make_smolmamba_pre_post_processors(config, dataset_stats)


def quiet():
    """Silence lerobot's prints ("Reducing the number of VLM layers ...") unless SMVA_VERBOSE is set."""
    import io

    if os.environ.get("SMVA_VERBOSE"):
        return contextlib.nullcontext()
    return contextlib.redirect_stdout(io.StringIO())
