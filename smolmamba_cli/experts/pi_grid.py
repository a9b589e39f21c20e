"""The pi study's grid (`smva params --policy pi0|pi05`): action mask {full, causal, none} x mixer {none, causal
Mamba-1, bidirectional Mamba-1}, and a parameter-matched control, with each cell's parameters and FLOPs.

The swap adds parameters (a block before each expert layer), so a cell that wins could win by its size. The
control is the registry's position-wise `mlp` mixer (no temporal mixing) at the width whose blocks come
closest to the causal Mamba blocks' parameters: it has the parameters and not the mixing.
"""

from __future__ import annotations

MASKS = ("full", "causal", "none")
MIXERS = (("attention", "causal"), ("mamba", "causal"), ("mamba", "bidirectional"))  # attention: no mixer
CONTROL = "mlp"
CONTROL_EXPANDS = range(1, 9)


def grid_configs(family: str, preset: str) -> dict:
    """{label: config} of the grid's nine cells, then the matched control (full mask)."""
    from .factory import label_of, make_config

    def config(mixer, **axes):
        return make_config(mixer, preset, policy=family, device="cpu", **axes)

    cells = {}
    for mask in MASKS:
        for mixer, direction in MIXERS:
            c = config(mixer, action_mask=mask, mixer_direction=direction)
            cells[label_of(c)] = c
    target = _mixer_params(config("mamba"), "mamba")
    expand = min(CONTROL_EXPANDS, key=lambda e: abs(_mixer_params(config(CONTROL, mlp_expand=e), CONTROL) - target))
    control = config(CONTROL, mlp_expand=expand)
    cells[label_of(control)] = control
    return cells


def _mixer_params(config, mixer: str) -> int:
    from .factory import make_policy
    from .pi import pi_param_counts

    return pi_param_counts(make_policy(config, "meta"))["components"][mixer]["total"]


def grid_rows(family: str, preset: str, flops: bool = True) -> list[dict]:
    """One row per cell: label, mask, mixer (none for lerobot's), direction, the expert's parameters with its
    mixer blocks, trainable and total parameters, and (flops) one call's FLOPs. The mask changes no shape (the
    same kernels run, masked), so each mixer's FLOPs are counted once, at the full mask."""
    from .factory import make_policy
    from .flops import architecture_flops
    from .pi import UNUSED_HEADS, pi_param_counts

    counted: dict[tuple, dict] = {}
    rows = []
    for label, config in grid_configs(family, preset).items():
        counts = pi_param_counts(make_policy(config, "meta"))
        mixer = config.temporal_mixer if config.adds_mixer else None
        comps = counts["components"]
        row = {
            "label": label,
            "action_mask": config.action_mask,
            "mixer": mixer or "none",
            "direction": config.mixer_direction if mixer else "",
            "expert_params": comps["expert"]["total"] + (comps[mixer]["total"] if mixer else 0),
            "mixer_params": comps[mixer]["total"] if mixer else 0,
            "trainable": counts["trainable"],
            "total": counts["total"],
            "unused_heads": comps[UNUSED_HEADS]["total"],
        }
        if flops:
            key = (mixer, row["direction"], getattr(config, "mlp_expand", None))
            if key not in counted:
                counted[key] = architecture_flops(config).as_dict()
            row["flops"] = counted[key]
        rows.append(row)
    return rows
