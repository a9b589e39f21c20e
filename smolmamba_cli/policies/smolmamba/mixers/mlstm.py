"""`mlstm`: xLSTM's matrix LSTM (Beck et al., 2024), our own PyTorch implementation (not the `xlstm` package).

Per head, with an exponential input gate and a sigmoid forget gate, stabilized in log space::

    C_t = f_t C_{t-1} + i_t v_t k_t^T / sqrt(d) ;  n_t = f_t n_{t-1} + i_t k_t / sqrt(d)
    h_t = C_t q_t / max(|n_t^T q_t|, 1)
    out = out_proj(GroupNorm_heads(h) * sigmoid(o_proj(u)))

computed in its parallel form over the chunk, h = (D o Q K^T / sqrt(d)) V / normalizer with the decay
matrix D[i, j] = exp(F_i - F_j + i_j - m_i) (F the cumulative log forget gates, m_i the row maximum), as
xLSTM's own parallel formulation; tests/test_mixers.py checks it against the recurrence above.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .base import ResidualMixerLayer
from .spec import MixerSpec


def mlstm_parallel(q, k, v, i_pre, f_pre):
    """q, k, v (b, L, H, d); input and forget gate pre-activations (b, L, H) -> h (b, L, H, d), from a zero
    state, in float32 (float64 stays float64)."""
    dtype = torch.float64 if q.dtype == torch.float64 else torch.float32
    q, k, v, i_pre, f_pre = (t.to(dtype).transpose(1, 2) for t in (q, k, v, i_pre, f_pre))  # heads first
    L = q.shape[2]
    log_f = torch.cumsum(F.logsigmoid(f_pre), dim=-1)  # (b, H, L)
    causal = torch.ones(L, L, dtype=torch.bool, device=q.device).tril()
    log_d = (log_f[..., :, None] - log_f[..., None, :] + i_pre[..., None, :]).masked_fill(~causal, -math.inf)
    m = log_d.amax(dim=-1, keepdim=True)  # the stabilizer: the largest log weight of each row
    scores = q @ k.transpose(-1, -2) / math.sqrt(q.shape[-1]) * torch.exp(log_d - m)
    normalizer = torch.maximum(scores.sum(-1, keepdim=True).abs(), torch.exp(-m))
    return ((scores / normalizer) @ v).transpose(1, 2)


class MLSTM(nn.Module):
    def __init__(
        self, d_model: int, num_heads: int = 4, head_dim: int = 224, eps: float = 1e-5, device=None, dtype=None
    ):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        inner = num_heads * head_dim
        self.num_heads, self.eps = num_heads, eps
        self.q_proj, self.k_proj, self.v_proj, self.o_proj = (
            nn.Linear(d_model, inner, bias=False, **factory) for _ in range(4)
        )
        self.igate = nn.Linear(d_model, num_heads, **factory)
        self.fgate = nn.Linear(d_model, num_heads, **factory)
        with torch.no_grad():  # as xLSTM: forget gates open (bias 3..6 across heads), input gates near 0
            self.fgate.bias.copy_(torch.linspace(3.0, 6.0, num_heads))
            self.igate.bias.normal_(0.0, 0.1)
        self.norm_weight = nn.Parameter(torch.ones(inner, **factory))  # per-head group norm, scale only
        self.out_proj = nn.Linear(inner, d_model, bias=False, **factory)

    def forward(self, u):
        b, L, _ = u.shape
        heads = (b, L, self.num_heads, -1)
        q, k, v = (proj(u).reshape(heads) for proj in (self.q_proj, self.k_proj, self.v_proj))
        h = mlstm_parallel(q, k, v, self.igate(u).float(), self.fgate(u).float())
        h = (h - h.mean(-1, keepdim=True)) * torch.rsqrt(h.var(-1, unbiased=False, keepdim=True) + self.eps)
        h = h.reshape(b, L, -1) * self.norm_weight.float() * torch.sigmoid(self.o_proj(u).float())
        return self.out_proj(h.to(u.dtype))


class MLSTMMixerLayer(ResidualMixerLayer):
    name = "mlstm"

    def make_mixer(self, d_model, device=None, dtype=None, num_heads=4, head_dim=224):
        return MLSTM(d_model, num_heads, head_dim, device=device, dtype=dtype)


SPEC = MixerSpec(
    "mlstm",
    "MLSTM",
    "xLSTM's matrix LSTM: exponential input gate, matrix memory per head",
    MLSTMMixerLayer,
    {"mlstm_num_heads": "num_heads", "mlstm_head_dim": "head_dim"},
)
