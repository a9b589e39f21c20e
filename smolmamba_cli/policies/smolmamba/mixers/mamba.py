"""`mamba` (model M1): a Mamba-1 block, the study's mixer."""

from __future__ import annotations

from torch import nn

from .base import ResidualMixerLayer
from .spec import MixerSpec


class MambaMixerLayer(ResidualMixerLayer):
    """`x + Mamba(RMSNorm(x))`, Mamba-1 with mamba_ssm's parameter names (see ../mamba.py)."""

    name = "mamba"

    def make_mixer(self, d_model, device=None, dtype=None, d_state=16, d_conv=4, expand=2) -> nn.Module:
        from ..mamba import Mamba

        # Mamba keeps A_log and D in float32 whatever `dtype` is (as mamba_ssm does).
        return Mamba(d_model, d_state=d_state, d_conv=d_conv, expand=expand, device=device, dtype=dtype)


SPEC = MixerSpec(
    "mamba",
    "M1",
    "Mamba-1: input-dependent (selective) state-space recurrence",
    MambaMixerLayer,
    {"mamba_d_state": "d_state", "mamba_d_conv": "d_conv", "mamba_expand": "expand"},
)
