"""`conv`: a causal depthwise convolution and a gated MLP, no state: mixing without recurrence.

It is Mamba's block without the selective scan (in_proj, causal depthwise conv + silu, gate, out_proj),
so against M1 it isolates what the recurrence adds over a fixed local window of d_conv positions."""

from __future__ import annotations

import torch.nn.functional as F
from torch import nn

from .base import ResidualMixerLayer
from .mlp import GatedMLP
from .spec import MixerSpec


class CausalConvGatedMLP(GatedMLP):
    """GatedMLP whose `u` first goes through a causal depthwise conv over the positions (kernel `kernel`)."""

    def __init__(self, d_model: int, kernel: int = 4, expand: int = 2, device=None, dtype=None):
        super().__init__(d_model, expand, device=device, dtype=dtype)
        self.conv1d = nn.Conv1d(
            self.d_inner, self.d_inner, kernel, groups=self.d_inner, padding=kernel - 1, device=device, dtype=dtype
        )

    def mix(self, u):
        # Left padding kernel - 1 and the first L outputs: position t sees positions t - kernel + 1 .. t.
        return F.silu(self.conv1d(u.transpose(1, 2))[..., : u.shape[1]].transpose(1, 2))


class ConvMixerLayer(ResidualMixerLayer):
    name = "conv"

    def make_mixer(self, d_model, device=None, dtype=None, kernel=4, expand=2) -> nn.Module:
        return CausalConvGatedMLP(d_model, kernel, expand, device=device, dtype=dtype)


SPEC = MixerSpec(
    "conv",
    "CONV",
    "a causal depthwise convolution with a gated MLP: local mixing, no state",
    ConvMixerLayer,
    {"conv_kernel": "kernel", "conv_expand": "expand"},
)
