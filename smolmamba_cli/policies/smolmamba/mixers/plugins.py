"""Mixers that other packages register: each entry point of the group `smva.mixers` names a MixerSpec.

A researcher's package adds a mixer without a change to smva (README: "Adding a mixer from your own
package"). Each entry point is loaded and its layer checked against the registry's shape contract once,
when the registry is imported; one that fails is left out with a one-line reason, so that it never stops
the built-in mixers, or another package's, from loading.
"""

from __future__ import annotations

import dataclasses
from importlib.metadata import entry_points

import torch

from .base import MixerLayer
from .spec import MixerSpec
from .widths import MixerWidths

GROUP = "smva.mixers"
# The contract is checked on a small input: a batch of 2, 7 positions, width 64 (divisible by the head
# counts real blocks use), so that importing the registry stays cheap.
_PROBE_SHAPE = (2, 7, 64)
_WIDTH_FIELDS = {f.name for f in dataclasses.fields(MixerWidths)}


def discover(registered: dict[str, MixerSpec]) -> tuple[dict[str, MixerSpec], dict[str, str]]:
    """({name: spec} of the entry points that load and keep the contract, {name: reason} of the others)."""
    found: dict[str, MixerSpec] = {}
    broken: dict[str, str] = {}
    for point in entry_points(group=GROUP):
        try:
            spec = point.load()
            check(point.name, spec, {**registered, **found})
        except Exception as e:  # anything a foreign package raises must leave the other mixers usable
            first = str(e).strip().splitlines()[0] if str(e).strip() else ""
            broken[point.name] = f"entry point {point.value}: {type(e).__name__}" + (f": {first}" if first else "")
            continue
        found[spec.name] = spec
    return found, broken


def check(name: str, spec: object, registered: dict[str, MixerSpec]) -> None:
    """TypeError/ValueError unless `spec` is a new MixerSpec named `name` whose layer maps
    (batch, L, d_model) to (batch, L, d_model) with finite values."""
    if not isinstance(spec, MixerSpec):
        raise TypeError(f"names a {type(spec).__name__}, not a MixerSpec")
    if spec.name != name:
        raise ValueError(f"its spec is named {spec.name!r}, not {name!r}")
    if name in registered:
        raise ValueError(f"mixer {name!r} is registered already")
    if spec.label.lower() in {s.label.lower() for s in registered.values()} | set(registered):
        raise ValueError(f"label {spec.label!r} is taken")
    if not (isinstance(spec.layer, type) and issubclass(spec.layer, MixerLayer)):
        raise TypeError("its layer is not a MixerLayer class")
    # A width option must be a config field, so that a checkpoint's config.json rebuilds the same block.
    unknown = sorted(set(spec.options) - _WIDTH_FIELDS)
    if unknown:
        raise ValueError(f"width option(s) {', '.join(unknown)} are not config fields")
    layer = spec.build(MixerWidths(), _PROBE_SHAPE[-1], 1e-5)
    with torch.no_grad():
        out = layer(torch.randn(_PROBE_SHAPE, generator=torch.Generator().manual_seed(0)))
    shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
    if shape != _PROBE_SHAPE:
        raise ValueError(f"breaks the shape contract: (batch, L, d_model) {_PROBE_SHAPE} -> {shape}")
    if not torch.isfinite(out).all():
        raise ValueError("breaks the shape contract: non-finite output")
