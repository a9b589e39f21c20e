"""`none`: the expert's self-attention decoder layers removed (the depth ablation).

The expert stream passes those layer indices unchanged; the cross-attention layers remain."""

from __future__ import annotations

from .base import MixerLayer
from .spec import MixerSpec


class RemovedLayer(MixerLayer):
    """No parameters, no computation: stands in the layer list only so that lerobot's indices stay put."""

    name = "none"

    def __init__(self, d_model: int, eps: float = 1e-5, device=None, dtype=None):
        super().__init__()

    def forward(self, hidden_states):
        return hidden_states


SPEC = MixerSpec("none", "NONE", "no layer: the self-attention layers removed", RemovedLayer, mixes_time=False)
