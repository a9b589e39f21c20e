"""The width options of every mixer's block, as config fields (prefixed by the mixer's name, gdn_ for
gated-deltanet): one set, shared by every policy family that takes a mixer, so that a checkpoint's
config.json rebuilds the same blocks."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class MixerWidths:
    mamba_d_state: int = 16
    mamba_d_conv: int = 4
    mamba_expand: int = 2
    mamba2_d_state: int = 128
    mamba2_d_conv: int = 4
    mamba2_expand: int = 2
    mamba2_head_dim: int = 48
    gdn_num_heads: int = 6
    gdn_head_dim: int = 96
    gdn_expand_v: int = 2
    gdn_d_conv: int = 4
    mlstm_num_heads: int = 4
    mlstm_head_dim: int = 224
    gru_expand: int = 1
    conv_kernel: int = 4
    conv_expand: int = 2
    mlp_expand: int = 2

    def check_widths(self, mixer: str) -> None:
        """ValueError unless every width option of `mixer`'s block is positive."""
        from . import get

        for name in get(mixer).options:
            if int(getattr(self, name)) <= 0:
                raise ValueError(f"{name} must be positive")
