"""`gated-deltanet`: Gated DeltaNet (Yang, Kautz & Hatamizadeh, 2024), the gated delta rule per head.

Maps (batch, L, d_model) -> (batch, L, d_model), causally along L::

    q, k, v = silu(causal depthwise conv(q_proj(u))), ... (k, v alike); q, k L2-normalized per head
    beta = sigmoid(b_proj(u)); g = -exp(A_log) * softplus(a_proj(u) + dt_bias)      # per head
    S_t = exp(g_t) S_{t-1} + beta_t k_t (v_t - exp(g_t) S_{t-1}^T k_t)^T ; o_t = S_t^T q_t / sqrt(d_k)
    out = o_proj(RMSNorm(o) * silu(g_proj(u)))                                        # per head

A state written by error correction (the delta rule) with a selective decay: against Mamba, a
different selective recurrence. The rule runs as a loop over the positions in pure PyTorch;
flash-linear-attention's `chunk_gated_delta_rule` takes over on CUDA when `fla` is installed.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from ..mamba import inverse_softplus
from .base import ResidualMixerLayer, log_once
from .spec import MixerSpec

try:
    from fla.ops.gated_delta_rule import chunk_gated_delta_rule
except ImportError:
    chunk_gated_delta_rule = None


def gated_delta_rule(q, k, v, g, beta):
    """q, k (b, L, H, d_k) (normalized), v (b, L, H, d_v), g (b, L, H) log decays, beta (b, L, H) ->
    o (b, L, H, d_v), from a zero state, in float32 (float64 stays float64)."""
    dtype = torch.float64 if q.dtype == torch.float64 else torch.float32
    q, k, v, g, beta = (t.to(dtype) for t in (q, k, v, g, beta))
    q = q * q.shape[-1] ** -0.5
    b, L, H, dk = k.shape
    S = k.new_zeros(b, H, dk, v.shape[-1])
    out = []
    for t in range(L):
        S = S * torch.exp(g[:, t])[..., None, None]
        error = v[:, t] - torch.einsum("bhk,bhkv->bhv", k[:, t], S)
        S = S + k[:, t, :, :, None] * (beta[:, t, :, None] * error)[:, :, None, :]
        out.append(torch.einsum("bhk,bhkv->bhv", q[:, t], S))
    return torch.stack(out, dim=1)


def _l2norm(x, eps=1e-6):
    return x * torch.rsqrt(x.pow(2).sum(-1, keepdim=True) + eps)


class GatedDeltaNet(nn.Module):
    def __init__(
        self,
        d_model: int,
        num_heads: int = 6,
        head_dim: int = 96,
        expand_v: int = 2,
        d_conv: int = 4,
        dt_min: float = 0.001,
        dt_max: float = 0.1,
        eps: float = 1e-5,
        device=None,
        dtype=None,
    ):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.num_heads, self.head_dim, self.head_v_dim = num_heads, head_dim, expand_v * head_dim
        key_dim, value_dim = num_heads * head_dim, num_heads * self.head_v_dim
        self.q_proj = nn.Linear(d_model, key_dim, bias=False, **factory)
        self.k_proj = nn.Linear(d_model, key_dim, bias=False, **factory)
        self.v_proj = nn.Linear(d_model, value_dim, bias=False, **factory)
        self.a_proj = nn.Linear(d_model, num_heads, bias=False, **factory)
        self.b_proj = nn.Linear(d_model, num_heads, bias=False, **factory)
        self.g_proj = nn.Linear(d_model, value_dim, bias=False, **factory)
        self.q_conv1d, self.k_conv1d, self.v_conv1d = (
            nn.Conv1d(n, n, d_conv, groups=n, padding=d_conv - 1, bias=False, **factory)
            for n in (key_dim, key_dim, value_dim)
        )
        # As flash-linear-attention: A uniform in [0, 16], softplus(dt_bias) log-uniform in [dt_min, dt_max];
        # both float32.
        self.A_log = nn.Parameter(torch.log(torch.empty(num_heads, device=device).uniform_(0, 16)))
        dt = torch.exp(torch.rand(num_heads, device=device) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min))
        self.dt_bias = nn.Parameter(inverse_softplus(dt))
        for p in (self.A_log, self.dt_bias):
            p._no_weight_decay = True
        self.o_norm_weight = nn.Parameter(torch.ones(self.head_v_dim, **factory))  # RMSNorm shared by the heads
        self.eps = eps
        self.o_proj = nn.Linear(value_dim, d_model, bias=False, **factory)

    def forward(self, u):
        b, L, _ = u.shape

        def conv(x, layer):  # causal short convolution, then silu
            return F.silu(layer(x.transpose(1, 2))[..., :L].transpose(1, 2))

        heads = (b, L, self.num_heads, -1)
        q = _l2norm(conv(self.q_proj(u), self.q_conv1d).reshape(heads).float())
        k = _l2norm(conv(self.k_proj(u), self.k_conv1d).reshape(heads).float())
        v = conv(self.v_proj(u), self.v_conv1d).reshape(heads)
        beta = torch.sigmoid(self.b_proj(u).float())
        g = -torch.exp(self.A_log.float()) * F.softplus(self.a_proj(u).float() + self.dt_bias)
        if chunk_gated_delta_rule is not None and u.is_cuda:
            log_once("gated delta rule on cuda: flash-linear-attention's chunk_gated_delta_rule")
            o, _ = chunk_gated_delta_rule(q, k, v.float(), g, beta)
        else:
            missing = "" if chunk_gated_delta_rule is not None else " (flash-linear-attention not installed)"
            log_once(f"gated delta rule on {u.device.type}: pure PyTorch loop{missing}")
            o = gated_delta_rule(q, k, v, g, beta)
        o = o * torch.rsqrt(o.pow(2).mean(-1, keepdim=True) + self.eps) * self.o_norm_weight.float()
        o = o * F.silu(self.g_proj(u).reshape(heads).float())
        return self.o_proj(o.reshape(b, L, -1).to(u.dtype))


class GatedDeltaNetMixerLayer(ResidualMixerLayer):
    name = "gated-deltanet"

    def make_mixer(self, d_model, device=None, dtype=None, num_heads=6, head_dim=96, expand_v=2, d_conv=4):
        return GatedDeltaNet(d_model, num_heads, head_dim, expand_v, d_conv, device=device, dtype=dtype)


SPEC = MixerSpec(
    "gated-deltanet",
    "GDN",
    "Gated DeltaNet: a delta-rule state with a selective decay per head",
    GatedDeltaNetMixerLayer,
    {"gdn_num_heads": "num_heads", "gdn_head_dim": "head_dim", "gdn_expand_v": "expand_v", "gdn_d_conv": "d_conv"},
)
