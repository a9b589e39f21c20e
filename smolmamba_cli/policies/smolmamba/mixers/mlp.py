"""`mlp`: a position-wise gated MLP at the same depth: no temporal mixing at all.

With about Mamba's parameters per layer, it separates "any temporal mixing" from "fewer parameters"."""

from __future__ import annotations

import torch.nn.functional as F
from torch import nn

from .base import ResidualMixerLayer
from .spec import MixerSpec


class GatedMLP(nn.Module):
    """`out_proj(mix(u) * silu(z))` with `u, z = in_proj(x)`, each expand * d_model wide; `mix` is the
    identity here (position-wise), a causal convolution in conv.py."""

    def __init__(self, d_model: int, expand: int = 2, device=None, dtype=None):
        super().__init__()
        self.d_inner = expand * d_model
        self.in_proj = nn.Linear(d_model, 2 * self.d_inner, bias=False, device=device, dtype=dtype)
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=False, device=device, dtype=dtype)

    def mix(self, u):
        return u

    def forward(self, x):
        u, z = self.in_proj(x).chunk(2, dim=-1)
        return self.out_proj(self.mix(u) * F.silu(z))


class MLPMixerLayer(ResidualMixerLayer):
    name = "mlp"

    def make_mixer(self, d_model, device=None, dtype=None, expand=2) -> nn.Module:
        return GatedMLP(d_model, expand, device=device, dtype=dtype)


SPEC = MixerSpec(
    "mlp", "MLP", "a position-wise gated MLP: no temporal mixing", MLPMixerLayer, {"mlp_expand": "expand"}, False
)
