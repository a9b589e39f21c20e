"""Parameter counts of B0 and M1, built on the meta device (no weights allocated, nothing downloaded)."""

from __future__ import annotations

PARAM_PRESETS = ("paper", "tiny")


def expert_counts(preset: str = "paper") -> dict:
    """{"B0": counts, "M1": counts} with `experts.param_counts` for each model.

    preset "paper" is the paper's architecture (SmolVLM2-500M-Video-Instruct, first 16 layers, expert
    width 0.75) built from the shipped config with load_vlm_weights=False; "tiny" is the test backbone.
    """
    from .errors import UserError
    from .experts import make_config, make_policy, param_counts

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
