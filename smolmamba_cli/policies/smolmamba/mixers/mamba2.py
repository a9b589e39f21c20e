"""`mamba2`: a Mamba-2 block (Dao & Gu, 2024): the state-space dual (SSD) scan, scalar decay per head.

Maps (batch, L, d_model) -> (batch, L, d_model), causally along L::

    z, xBC, dt = in_proj(u).split(d_inner, d_inner + 2 * d_state, n_heads)
    x, B, C = silu(causal depthwise conv1d(xBC)).split(d_inner, d_state, d_state)   # one group
    dt = softplus(dt + dt_bias); A = -exp(A_log)                                    # per head
    h_t = exp(dt_t A) h_{t-1} + dt_t B_t x_t^T ; y_t = C_t h_t + D x_t               # per head
    out = out_proj(RMSNorm(y * silu(z)))

The scan runs as SSD's quadratic (attention-like) form over the whole chunk, y = (L o C B^T) (dt x) with
L[i, j] = exp(sum_{j < k <= i} dt_k A): exact, and at 50 positions one batched product. mamba_ssm's
`mamba_chunk_scan_combined` takes over on CUDA when it is installed. Parameter names and shapes are those
of mamba_ssm's `Mamba2` and transformers' `Mamba2Mixer` (n_groups 1), so state dicts load across them.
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
    from mamba_ssm.ops.triton.ssd_combined import mamba_chunk_scan_combined
except ImportError:
    mamba_chunk_scan_combined = None


def ssd_scan(x, dt, A, B, C):
    """SSD in its quadratic form. x (b, L, H, P), dt (b, L, H) after the softplus, A (H,) negative, B and C
    (b, L, N) shared by the heads -> y (b, L, H, P), in float32 (float64 stays float64), without the D skip."""
    dtype = torch.float64 if x.dtype == torch.float64 else torch.float32
    x, dt, A, B, C = (t.to(dtype) for t in (x, dt, A, B, C))
    a = torch.cumsum(dt * A, dim=1)  # (b, L, H): log of the decay from position 0 through t
    L = x.shape[1]
    causal = torch.ones(L, L, dtype=torch.bool, device=x.device).tril()
    # seg[b, h, i, j] = a_i - a_j, the log decay from j to i; -inf above the diagonal (no future position).
    seg = (a.transpose(1, 2)[..., :, None] - a.transpose(1, 2)[..., None, :]).masked_fill(~causal, -math.inf)
    scores = torch.exp(seg) * torch.einsum("bin,bjn->bij", C, B)[:, None]  # (b, H, L, L)
    return torch.einsum("bhij,bjhp->bihp", scores, x * dt[..., None])


class Mamba2(nn.Module):
    def __init__(
        self,
        d_model: int,
        d_state: int = 128,
        d_conv: int = 4,
        expand: int = 2,
        head_dim: int = 48,
        dt_min: float = 0.001,
        dt_max: float = 0.1,
        dt_init_floor: float = 1e-4,
        eps: float = 1e-5,
        device=None,
        dtype=None,
    ):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.d_model, self.d_state, self.d_conv, self.expand = d_model, d_state, d_conv, expand
        self.d_inner = expand * d_model
        if self.d_inner % head_dim:
            raise ValueError(f"mamba2_head_dim {head_dim} must divide expand * d_model = {self.d_inner}")
        self.head_dim, self.n_heads = head_dim, self.d_inner // head_dim
        conv_dim = self.d_inner + 2 * d_state
        self.in_proj = nn.Linear(d_model, self.d_inner + conv_dim + self.n_heads, bias=False, **factory)
        self.conv1d = nn.Conv1d(conv_dim, conv_dim, d_conv, groups=conv_dim, padding=d_conv - 1, **factory)
        # As mamba_ssm: softplus(dt_bias) log-uniform in [dt_min, dt_max]; A_log, D and dt_bias float32.
        dt = torch.exp(
            torch.rand(self.n_heads, device=device) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)
        ).clamp(min=dt_init_floor)
        self.dt_bias = nn.Parameter(inverse_softplus(dt))
        self.A_log = nn.Parameter(torch.log(torch.arange(1, self.n_heads + 1, dtype=torch.float32, device=device)))
        self.D = nn.Parameter(torch.ones(self.n_heads, device=device))
        for p in (self.dt_bias, self.A_log, self.D):
            p._no_weight_decay = True
        self.norm = _GatedRMSNorm(self.d_inner, eps, **factory)
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=False, **factory)

    def forward(self, u):
        b, L, _ = u.shape
        z, xBC, dt = self.in_proj(u).split([self.d_inner, self.d_inner + 2 * self.d_state, self.n_heads], dim=-1)
        xBC = F.silu(self.conv1d(xBC.transpose(1, 2))[..., :L].transpose(1, 2))
        x, B, C = xBC.split([self.d_inner, self.d_state, self.d_state], dim=-1)
        x = x.reshape(b, L, self.n_heads, self.head_dim)
        A = -torch.exp(self.A_log.float())
        if mamba_chunk_scan_combined is not None and u.is_cuda:
            log_once("mamba2 scan on cuda: mamba_ssm's mamba_chunk_scan_combined")
            y = mamba_chunk_scan_combined(
                x, dt, A, B[:, :, None], C[:, :, None], chunk_size=64, D=self.D, dt_bias=self.dt_bias, dt_softplus=True
            )
        else:
            log_once(
                f"mamba2 scan on {u.device.type}: pure PyTorch SSD"
                + ("" if mamba_chunk_scan_combined else " (mamba_ssm not installed)")
            )
            dt = F.softplus(dt.to(self.dt_bias.dtype) + self.dt_bias)
            y = ssd_scan(x, dt, A, B, C) + x.to(self.D.dtype) * self.D[:, None]
        return self.out_proj(self.norm(y.reshape(b, L, self.d_inner), z).to(u.dtype))


class _GatedRMSNorm(nn.Module):
    """RMSNorm(y * silu(z)) * weight over all d_inner channels (one group), in float32."""

    def __init__(self, d: int, eps: float, device=None, dtype=None):
        super().__init__()
        self.weight = nn.Parameter(torch.ones(d, device=device, dtype=dtype))
        self.eps = eps

    def forward(self, y, z):
        y = y.float() * F.silu(z.float())
        return self.weight * (y * torch.rsqrt(y.pow(2).mean(-1, keepdim=True) + self.eps)).to(self.weight.dtype)


class Mamba2MixerLayer(ResidualMixerLayer):
    name = "mamba2"

    def make_mixer(self, d_model, device=None, dtype=None, d_state=128, d_conv=4, expand=2, head_dim=48):
        return Mamba2(d_model, d_state, d_conv, expand, head_dim, device=device, dtype=dtype)


SPEC = MixerSpec(
    "mamba2",
    "M2",
    "Mamba-2: the SSD scan, a scalar input-dependent decay per head",
    Mamba2MixerLayer,
    {"mamba2_d_state": "d_state", "mamba2_d_conv": "d_conv", "mamba2_expand": "expand", "mamba2_head_dim": "head_dim"},
)
