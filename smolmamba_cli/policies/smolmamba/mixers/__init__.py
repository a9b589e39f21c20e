"""The registry of temporal mixers for the action expert: one module per mixer.

Each mixer (but `attention`, lerobot's own layers) is a layer class that replaces every self-attention
decoder layer of the expert (expert layer i with i % self_attn_every_n_layers == 0), a pre-norm residual
block over the action positions; the cross-attention layers, the frozen VLM, the projections, the loss
and the sampler are unchanged. `SPECS` lists them in the order tables show them, then the mixers other
packages register through the entry point group `smva.mixers` (`plugins`); `BROKEN` names those that did
not load, with why.
"""

from __future__ import annotations

from . import attention, conv, gated_deltanet, gru, mamba, mamba2, mlp, mlstm, none, plugins
from .base import MixerLayer, ResidualMixerLayer
from .spec import MixerSpec

SPECS: dict[str, MixerSpec] = {
    m.SPEC.name: m.SPEC for m in (attention, mamba, mamba2, gated_deltanet, mlstm, gru, conv, mlp, none)
}
# Last, once MixerSpec and the layer bases above are bound: a plugin imports them from this package.
_PLUGINS, BROKEN = plugins.discover(SPECS)
SPECS.update(_PLUGINS)
MIXERS = tuple(SPECS)


def get(name: str) -> MixerSpec:
    """The spec of a registered mixer; ValueError naming the registered ones otherwise. A registered one wins
    over a plugin that failed under its name (a plugin that clashed with it never replaces it)."""
    if name in SPECS:
        return SPECS[name]
    if name in BROKEN:
        raise ValueError(f"mixer {name!r} did not load: {BROKEN[name]}")
    raise ValueError(f"temporal_mixer must be one of {', '.join(MIXERS)}, got {name!r}")


__all__ = ["BROKEN", "MIXERS", "SPECS", "MixerLayer", "MixerSpec", "ResidualMixerLayer", "get"]
