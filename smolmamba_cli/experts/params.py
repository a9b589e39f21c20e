"""Parameter counts of every mixer's expert (B0, M1, ...), built on the meta device (no weights allocated,
nothing downloaded), and the FLOPs of one policy call of each (experts.flops, no weights either)."""

from __future__ import annotations

PARAM_PRESETS = ("paper", "tiny")


def expert_counts(preset: str = "paper") -> dict:
    """{label: counts} for every registered mixer in registry order (B0, M1, GRU, ...): `param_counts`
    of its model, with "mixer" its name.

    preset "paper" is the paper's architecture (SmolVLM2-500M-Video-Instruct, first 16 layers, expert
    width 0.75) built from the shipped config with load_vlm_weights=False; "tiny" is the test backbone.
    """
    from .factory import make_policy

    return {
        label: {"mixer": config.temporal_mixer, **param_counts(make_policy(config, device="meta"))}
        for label, config in _configs(preset).items()
    }


def expert_flops(preset: str = "paper") -> dict:
    """{label: {"prefix", "expert", "total"}} for every registered mixer in registry order: the FLOPs of one
    policy call (one LIBERO observation -> one chunk) at the preset, counted from the architecture
    (experts.flops.architecture_flops: no weights, no download)."""
    from .flops import architecture_flops

    return {label: architecture_flops(config).as_dict() for label, config in _configs(preset).items()}


def _configs(preset: str) -> dict:
    """{label: config} of every registered mixer at a params preset (see expert_counts)."""
    from ..errors import UserError
    from .factory import LABELS, make_config

    if preset not in PARAM_PRESETS:
        raise UserError(f"unknown preset {preset!r} (choose from {', '.join(PARAM_PRESETS)})")
    config_preset = "paper-arch" if preset == "paper" else "tiny"
    return {label: make_config(mixer, config_preset, device="cpu") for mixer, label in LABELS.items()}


def reduction(b0: int, m1: int) -> float:
    """Relative change M1 vs B0 in percent (negative = fewer parameters)."""
    return 100.0 * (m1 - b0) / b0 if b0 else 0.0


def param_counts(policy) -> dict:
    """Trainable and total parameters of a policy, overall and per component.

    {"trainable", "total", "components": {name: {"trainable", "total", "layers"}}} with components
    vlm, self_attn, the mixer's layers under its name (mamba, gru, ...; none: the removed layers, 0
    parameters), cross_attn (expert decoder layers by kind), expert_norm, projections; their totals sum
    to the overall total (shared tensors counted once). A pi policy's are experts.pi.pi_param_counts.
    """
    from ..policies.smolmamba.mixers import MixerLayer
    from .pi import family_of, pi_param_counts

    if family_of(policy.config) != "smolvla":
        return pi_param_counts(policy)
    model = policy.model
    vwe = model.vlm_with_expert
    n = vwe.self_attn_every_n_layers
    cross = "cross" in vwe.attention_mode
    mixer = policy.config.temporal_mixer
    layer_kinds = ("self_attn", mixer, "cross_attn") if mixer != "attention" else ("self_attn", "cross_attn")
    groups: dict[str, list] = {k: [] for k in ("vlm", *layer_kinds, "expert_norm", "projections")}
    groups["vlm"].append(vwe.vlm)
    for k, layer in enumerate(vwe.lm_expert.layers):
        if isinstance(layer, MixerLayer):
            groups[layer.name].append(layer)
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
    for key in ("vlm", *layer_kinds, "projections", "expert_norm"):
        tr = tot = 0
        for module in groups[key]:
            for p in module.parameters():
                if id(p) in seen:
                    continue
                seen.add(id(p))
                tot += p.numel()
                tr += p.numel() if p.requires_grad else 0
        comps[key] = {"trainable": tr, "total": tot}
        if key in layer_kinds:
            comps[key]["layers"] = len(groups[key])
    rest_tr = rest_tot = 0
    for p in policy.parameters():
        if id(p) not in seen:
            seen.add(id(p))
            rest_tot += p.numel()
            rest_tr += p.numel() if p.requires_grad else 0
    if rest_tot:
        comps["other"] = {"trainable": rest_tr, "total": rest_tot}
    ordered = {k: comps[k] for k in ("vlm", *layer_kinds, "expert_norm", "projections", "other") if k in comps}
    return {
        "trainable": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "total": sum(p.numel() for p in policy.parameters()),
        "components": ordered,
    }
