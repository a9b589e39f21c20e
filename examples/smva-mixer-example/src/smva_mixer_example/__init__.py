"""`ema`: a learned exponential moving average per channel, a linear time-invariant recurrence.

y_t = (1 - a) * sum_{s <= t} a^(t - s) u_s with u = in_proj(x) and one decay a in (0, 1) per channel,
then out_proj(y). Its decay does not depend on the input, so against M1 (whose step size does) it is the
control for Mamba's selectivity alone. It follows smva's shape contract: ResidualMixerLayer wraps it as
`x + mixer(RMSNorm(x))`, and `mixer` maps (batch, L, d_model) to (batch, L, d_model), causally.
"""

from __future__ import annotations

import torch
from torch import nn

from smolmamba_cli.policies.smolmamba.mixers import MixerSpec, ResidualMixerLayer


class EMA(nn.Module):
    def __init__(self, d_model: int, device=None, dtype=None):
        super().__init__()
        self.in_proj = nn.Linear(d_model, d_model, bias=False, device=device, dtype=dtype)
        # sigmoid(0) = 0.5: each channel starts by halving the past at every position.
        self.decay_logit = nn.Parameter(torch.zeros(d_model, device=device, dtype=dtype))
        self.out_proj = nn.Linear(d_model, d_model, bias=False, device=device, dtype=dtype)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        u = self.in_proj(x)
        t = torch.arange(x.shape[1], device=x.device)
        lag = t[:, None] - t[None, :]  # (L, L): t - s
        log_a = nn.functional.logsigmoid(self.decay_logit)
        # kernel[t, s, c] = a_c^(t - s) for s <= t and 0 after t: the causal mask of the recurrence.
        kernel = torch.exp(lag.clamp(min=0)[..., None] * log_a) * (lag >= 0)[..., None]
        y = torch.einsum("tsc,bsc->btc", kernel, u) * (1 - log_a.exp())
        return self.out_proj(y)


class EMAMixerLayer(ResidualMixerLayer):
    name = "ema"

    def make_mixer(self, d_model, device=None, dtype=None) -> nn.Module:
        return EMA(d_model, device=device, dtype=dtype)


SPEC = MixerSpec("ema", "EMA", "a learned per-channel moving average: recurrence without selectivity", EMAMixerLayer)
