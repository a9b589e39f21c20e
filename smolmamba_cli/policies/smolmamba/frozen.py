"""Weights frozen for a call: lerobot's RTC guidance enables grad inside its denoising step, and weights
that still require grad there would make the expert's forward build a graph (and route M1's scan off its
fused path, see selective_scan / cpu_fused.applies). The guidance needs no gradient of the weights."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


@contextlib.contextmanager
def frozen_weights(module) -> Iterator[None]:
    """Within the block no parameter of `module` requires grad; after it, those that did, do again."""
    trainable = [p for p in module.parameters() if p.requires_grad]
    for p in trainable:
        p.requires_grad_(False)
    try:
        yield
    finally:
        for p in trainable:
            p.requires_grad_(True)
