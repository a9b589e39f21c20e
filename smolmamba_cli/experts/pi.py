"""The second VLA family: lerobot's pi0 and pi0.5 with the study's axes (policies/pimamba).

A pi model is named by its family and its cell of the grid: action_mask x mixer (+ direction), e.g.
PI05 (lerobot's pi0.5: full mask, no mixer), PI05-causal, PI05-none+M1bi. Presets: "paper" (lerobot's
sizes: PaliGemma 2B + Gemma 300M expert, built with random weights unless `--init` loads them), "tiny"
(pimamba.tiny: small Gemma and vision configs, the tiny SmolVLM backbone's local tokenizer).
"""

from __future__ import annotations

import dataclasses

from ..errors import UserError

FAMILIES = ("smolvla", "pi0", "pi05")
PI_FAMILIES = ("pi0", "pi05")
PI_PRESETS = ("paper", "tiny")
TINY_CHUNK = 10  # the tiny preset's chunk (and steps run per chunk)


def family_of(config) -> str:
    """smolvla, pi0 or pi05: which family a config (or checkpoint config type) belongs to."""
    kind = getattr(config, "type", config)
    return {"pi0mamba": "pi0", "pi05mamba": "pi05"}.get(kind, "smolvla")


def pi_label(config) -> str:
    """The default label of a pi model: its family, then its cell when it is not lerobot's own."""
    from ..policies.smolmamba.mixers import SPECS

    label = "PI0" if config.type == "pi0mamba" else "PI05"
    if config.action_mask != "full":
        label += f"-{config.action_mask}"
    if config.adds_mixer:
        mixer = SPECS[config.temporal_mixer].label
        label += f"+{mixer}" + ("bi" if config.mixer_direction == "bidirectional" else "")
    return label


def make_pi_config(family: str, mixer: str, preset: str, features: tuple[dict, dict], **overrides):
    """A PI0MambaConfig / PI05MambaConfig of a registered mixer's name at a preset, with (input, output)
    `features` (experts.make_config gives LIBERO's, and resolves a mixer's label) and field overrides (the
    axes action_mask, mixer_direction and the mixer's widths among them)."""
    from ..policies.pimamba import PI0MambaConfig, PI05MambaConfig
    from ..policies.pimamba.tiny import TINY_IMAGE

    if family not in PI_FAMILIES:
        raise UserError(f"unknown policy family {family!r} (choose from {', '.join(FAMILIES)})")
    if preset not in PI_PRESETS:
        raise UserError(f"the {family} family has the presets {', '.join(PI_PRESETS)}, not {preset!r}")
    cls = PI0MambaConfig if family == "pi0" else PI05MambaConfig
    kwargs = {"temporal_mixer": mixer, "input_features": features[0], "output_features": features[1]}
    if preset == "tiny":
        kwargs |= {
            "size": "tiny",
            "image_resolution": (TINY_IMAGE, TINY_IMAGE),
            "chunk_size": TINY_CHUNK,
            "n_action_steps": TINY_CHUNK,
            "tokenizer_max_length": 48,
        }
    unknown = sorted(set(overrides) - {f.name for f in dataclasses.fields(cls)})
    if unknown:
        raise UserError(f"unknown config field(s): {', '.join(unknown)}")
    try:
        return cls(**{**kwargs, **overrides})
    except ValueError as exc:
        raise UserError(f"invalid config: {exc}") from None


def make_pi_policy(config, device: str | None = None):
    """The pi policy of a config on `device` (default config.device); "meta" allocates nothing (counts)."""
    import torch

    from ..policies.pimamba import PI0MambaPolicy, PI05MambaPolicy

    cls = PI0MambaPolicy if config.type == "pi0mamba" else PI05MambaPolicy
    if device != "meta":
        policy = cls(config)
        return policy.to(device) if device else policy
    kept, config.device = config.device, "meta"  # lerobot's __init__ moves the model to config.device
    try:
        with torch.device("meta"):
            return cls(config)
    finally:
        config.device = kept


def make_pi_processors(config, dataset_stats: dict | None = None, tokenizer: str | None = None):
    """lerobot's pi0 / pi0.5 processors, reading prompts with `tokenizer` (a local dir) if given, else with
    the tiny backbone's tokenizer at the tiny size and PaliGemma's (lerobot's makers) at the paper size."""
    from ..policies.pimamba import make_pi0mamba_pre_post_processors, make_pi05mamba_pre_post_processors
    from .tiny_backbone import build_tiny_backbone

    if tokenizer is None and config.size == "tiny":
        tokenizer = str(build_tiny_backbone())
    make = make_pi0mamba_pre_post_processors if config.type == "pi0mamba" else make_pi05mamba_pre_post_processors
    return make(config, dataset_stats, tokenizer_name=tokenizer)


UNUSED_HEADS = "unused_heads"  # the component of pi_param_counts that no forward reads


def pi_param_counts(policy) -> dict:
    """Trainable and total parameters of a pi policy, per component: vlm (PaliGemma: vision + language),
    expert (the action Gemma), the mixer blocks under the mixer's name, projections; like `param_counts`.

    Both Gemmas' vocabulary heads (PaliGemma's and the expert's: 526M + 263M at paper size) are built by
    lerobot but read by no forward (the prefix is embedded, the expert's output goes to action_out_proj):
    they are counted apart, as UNUSED_HEADS, so that the expert's count is the one the swap changes."""
    model = policy.model
    pwe = model.paligemma_with_expert
    mixer = policy.config.temporal_mixer if policy.config.adds_mixer else None
    heads = [pwe.paligemma.lm_head, pwe.gemma_expert.lm_head]
    groups = {"vlm": [pwe.paligemma.model], "expert": [pwe.gemma_expert.model]}
    if mixer:
        groups[mixer] = [pwe.action_mixers]
    groups["projections"] = [m for _, m in model.named_children() if m is not pwe]
    groups[UNUSED_HEADS] = heads
    comps = {}
    for key, modules in groups.items():
        params = [p for m in modules for p in m.parameters()]
        comps[key] = {
            "trainable": sum(p.numel() for p in params if p.requires_grad),
            "total": sum(p.numel() for p in params),
        }
        if key == mixer:
            comps[key]["layers"] = len(pwe.action_mixers)
    return {
        "trainable": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "total": sum(p.numel() for p in policy.parameters()),
        "components": comps,
    }
