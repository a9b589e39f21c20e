"""`gru`: a single-direction torch.nn.GRU: recurrence whose state update is not selective in Mamba's sense.

Against M1 it asks whether Mamba's input-dependent step size matters, or any learned recurrence does."""

from __future__ import annotations

from torch import nn

from .base import ResidualMixerLayer
from .spec import MixerSpec


class GRUMixer(nn.Module):
    """GRU over the positions from a zero state; hidden size expand * d_model, projected back when it differs."""

    def __init__(self, d_model: int, expand: int = 1, device=None, dtype=None):
        super().__init__()
        hidden = expand * d_model
        self.gru = nn.GRU(d_model, hidden, batch_first=True, device=device, dtype=dtype)
        # At expand 1 the GRU's output is already d_model wide: no projection (and fewer parameters than Mamba).
        self.out_proj = nn.Linear(hidden, d_model, bias=False, device=device, dtype=dtype) if expand != 1 else None

    def forward(self, x):
        y, _ = self.gru(x)
        return y if self.out_proj is None else self.out_proj(y)


class GRUMixerLayer(ResidualMixerLayer):
    name = "gru"

    def make_mixer(self, d_model, device=None, dtype=None, expand=1) -> nn.Module:
        return GRUMixer(d_model, expand, device=device, dtype=dtype)


SPEC = MixerSpec("gru", "GRU", "a GRU: recurrence without selectivity", GRUMixerLayer, {"gru_expand": "expand"})
