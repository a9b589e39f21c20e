"""Parameter counts of B0 and M1, built on the meta device (no weights allocated, nothing downloaded)."""

from __future__ import annotations

PARAM_PRESETS = ("paper", "tiny")


def expert_counts(preset: str = "paper") -> dict:
    """{"B0": counts, "M1": counts} with `experts.param_counts` for each model.

    preset "paper" is the paper's architecture (SmolVLM2-500M-Video-Instruct, first 16 layers, expert
    width 0.75) built from the shipped config with load_vlm_weights=False; "tiny" is the test backbone.
    """
    from ..errors import UserError
    from .factory import make_config, make_policy

    if preset not in PARAM_PRESETS:
        raise UserError(f"unknown preset {preset!r} (choose from {', '.join(PARAM_PRESETS)})")
    config_preset = "paper-arch" if preset == "paper" else "tiny"
    out = {}
    for label, mixer in (("B0", "attention"), ("M1", "mamba")):
        config = make_config(mixer, config_preset, device="cpu")
        out[label] = param_counts(make_policy(config, device="meta"))
    return out


def reduction(b0: int, m1: int) -> float:
    """Relative change M1 vs B0 in percent (negative = fewer parameters)."""
    return 100.0 * (m1 - b0) / b0 if b0 else 0.0


def param_counts(policy) -> dict:
    """Trainable and total parameters of a policy, overall and per component.

    {"trainable", "total", "components": {name: {"trainable", "total", "layers"}}} with components
    vlm, self_attn, mamba, cross_attn (expert decoder layers by kind), expert_norm, projections; their
    totals sum to the overall total (shared tensors counted once).
    """
    from ..policies.smolmamba import MambaMixerLayer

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
    ordered = {
        k: comps[k]
        for k in ("vlm", "self_attn", "mamba", "cross_attn", "expert_norm", "projections", "other")
        if k in comps
    }
    return {
        "trainable": sum(p.numel() for p in policy.parameters() if p.requires_grad),
        "total": sum(p.numel() for p in policy.parameters()),
        "components": ordered,
    }
