"""Mamba-1 block (Gu & Dao, 2023) in plain PyTorch.

Maps (batch, L, d_model) -> (batch, L, d_model), causally along L::

    x, z = in_proj(u).chunk(2)                 # d_inner = expand * d_model each
    x = silu(causal depthwise conv1d(x))
    dt, B, C = x_proj(x).split(dt_rank, d_state, d_state)
    delta = softplus(dt_proj(dt))              # per-channel step size, dt_proj's bias inside the softplus
    y = selective_scan(x, delta, A=-exp(A_log), B, C, D) * silu(z)
    out = out_proj(y)

Parameter names, shapes and initialization are those of ``mamba_ssm``'s ``Mamba``
(also used by mamba.py and transformers' ``MambaMixer``), so state dicts load
across them.
"""

import math

import torch
import torch.nn.functional as F
from torch import nn

from . import cpu_fused
from .selective_scan import selective_scan


def inverse_softplus(x: torch.Tensor) -> torch.Tensor:
    """The bias whose softplus is `x`: how Mamba-style blocks (Mamba, Mamba-2, gated delta rule) set their
    initial step sizes."""
    return x + torch.log(-torch.expm1(-x))


class Mamba(nn.Module):
    def __init__(
        self,
        d_model,
        d_state=16,
        d_conv=4,
        expand=2,
        dt_rank="auto",
        dt_min=0.001,
        dt_max=0.1,
        dt_init="random",
        dt_scale=1.0,
        dt_init_floor=1e-4,
        conv_bias=True,
        bias=False,
        device=None,
        dtype=None,
    ):
        super().__init__()
        factory = {"device": device, "dtype": dtype}
        self.d_model, self.d_state, self.d_conv, self.expand = d_model, d_state, d_conv, expand
        self.d_inner = expand * d_model
        self.dt_rank = math.ceil(d_model / 16) if dt_rank == "auto" else dt_rank

        self.in_proj = nn.Linear(d_model, 2 * self.d_inner, bias=bias, **factory)
        self.conv1d = nn.Conv1d(
            self.d_inner, self.d_inner, d_conv, groups=self.d_inner, padding=d_conv - 1, bias=conv_bias, **factory
        )
        self.x_proj = nn.Linear(self.d_inner, self.dt_rank + 2 * d_state, bias=False, **factory)
        self.dt_proj = nn.Linear(self.dt_rank, self.d_inner, bias=True, **factory)
        self.out_proj = nn.Linear(self.d_inner, d_model, bias=bias, **factory)

        # dt_proj's bias sets the initial step size: softplus(bias) is log-uniform in [dt_min, dt_max].
        std = self.dt_rank**-0.5 * dt_scale
        with torch.no_grad():
            if dt_init == "constant":
                self.dt_proj.weight.fill_(std)
            elif dt_init == "random":
                self.dt_proj.weight.uniform_(-std, std)
            else:
                raise ValueError(f"dt_init must be 'constant' or 'random', got {dt_init!r}")
            dt = torch.exp(
                torch.rand(self.d_inner, **factory) * (math.log(dt_max) - math.log(dt_min)) + math.log(dt_min)
            ).clamp(min=dt_init_floor)
            self.dt_proj.bias.copy_(inverse_softplus(dt))
        self.dt_proj.bias._no_reinit = True

        # S4D-real initialization: A[:, n] = -(n + 1) in every channel. A_log and D stay
        # float32 whatever dtype is, as in mamba_ssm.
        A = torch.arange(1, d_state + 1, dtype=torch.float32, device=device).repeat(self.d_inner, 1)
        self.A_log = nn.Parameter(torch.log(A))
        self.D = nn.Parameter(torch.ones(self.d_inner, device=device))
        self.A_log._no_weight_decay = True
        self.D._no_weight_decay = True

    def forward(self, hidden_states):
        L = hidden_states.shape[1]
        x, z = self.in_proj(hidden_states).chunk(2, dim=-1)
        if cpu_fused.applies(x, self.conv1d.weight):
            x = cpu_fused.conv_silu_cpu(x, self.conv1d.weight, self.conv1d.bias)
        else:  # contiguous before the silu: on the conv's strided layout silu is several times slower
            x = F.silu(self.conv1d(x.transpose(1, 2))[..., :L].transpose(1, 2).contiguous())
        dt, B, C = self.x_proj(x).split([self.dt_rank, self.d_state, self.d_state], dim=-1)
        # dt_proj's bias goes to the scan, which adds it in float32 before the softplus.
        delta = F.linear(dt, self.dt_proj.weight)
        A = -torch.exp(self.A_log.float())
        y = selective_scan(x, delta, A, B, C, self.D, z, self.dt_proj.bias, delta_softplus=True)
        return self.out_proj(y)
