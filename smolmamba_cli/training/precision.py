"""Training precision: how the trainable weights are stored and whether the forward pass runs under autocast.

- "lerobot" (default): exactly what lerobot-train does for SmolVLA. Its config has no `dtype` and
  `use_amp` is off, so accelerate runs without autocast; the weights keep the dtypes lerobot builds
  them in. With pretrained VLM weights (loaded in bf16) that is a bf16 action expert next to fp32
  state/action/time projections, and AdamW updates the bf16 weights directly (late in the cosine
  schedule most of those updates round away). With a randomly initialised backbone everything is fp32.
- "fp32": every trainable weight in fp32, no autocast (the frozen VLM stays as loaded).
- "bf16-mixed": fp32 master weights, forward under bf16 autocast.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

from ..errors import UserError

if TYPE_CHECKING:  # `smva runs` describes precisions without importing torch
    import torch

PRECISIONS = ("lerobot", "fp32", "bf16-mixed")
_AUTOCAST = {"lerobot": "no", "fp32": "no", "bf16-mixed": "bf16"}  # accelerate's mixed_precision


def check_precision(name: str) -> str:
    if name not in PRECISIONS:
        raise UserError(f"unknown precision {name!r} (choose from {', '.join(PRECISIONS)})")
    return name


def mixed_precision(name: str) -> str:
    """accelerate's `mixed_precision` for a precision."""
    return _AUTOCAST[check_precision(name)]


def apply(policy: torch.nn.Module, name: str) -> torch.nn.Module:
    """Put the trainable weights in the precision's storage dtype (in place); "lerobot" leaves them as built."""
    if check_precision(name) != "lerobot":
        for p in policy.parameters():
            if p.requires_grad and p.is_floating_point():
                p.data = p.data.float()
    return policy


def param_dtypes(policy: torch.nn.Module) -> dict[str, dict[str, int]]:
    """Parameter counts by dtype, trainable and frozen: {"trainable": {"bfloat16": n, ...}, "frozen": {...}}."""
    out: dict[str, Counter] = {"trainable": Counter(), "frozen": Counter()}
    for p in policy.parameters():
        out["trainable" if p.requires_grad else "frozen"][str(p.dtype).removeprefix("torch.")] += p.numel()
    return {k: dict(sorted(v.items())) for k, v in out.items()}


def describe(precision: str | None, dtypes: dict | None) -> str:
    """'lerobot (trainable bfloat16 99.5M, float32 0.4M)' for tables; '' when unknown."""
    if not precision:
        return ""
    trainable = (dtypes or {}).get("trainable") or {}
    parts = [f"{d} {n / 1e6:.1f}M" if n >= 1e5 else f"{d} {n:,}" for d, n in trainable.items()]
    return precision + (f" (trainable {', '.join(parts)})" if parts else "")
