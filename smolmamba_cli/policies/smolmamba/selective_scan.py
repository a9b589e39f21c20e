"""Mamba-1 selective scan in plain PyTorch, with a hand-written backward.

Recurrence, per batch b, channel d and state n (h_{-1} = 0)::

    h_t = exp(delta_t * A) * h_{t-1} + delta_t * B_t * u_t
    y_t = C_t . h_t  (+ D * u_t, then * silu(z_t) when given)

Autograd over a python loop of positions, or over a parallel scan, materializes
several (batch, L, d_inner, d_state) tensors, and moving those through memory is
what costs on CPU. Here the forward updates one running state in place (laid out
(batch, d_state, d_inner), so broadcasts and reductions run along the contiguous
d_inner axis, and small enough to stay in cache) and keeps a copy every CHUNK
steps. The backward walks the chunks in reverse, recomputes a chunk's states from
its checkpoint into a reused buffer, and runs the reverse-time recurrence::

    dL/dh_t = C_t * dy_t + exp(delta_{t+1} * A) * dL/dh_{t+1}

So at most L / CHUNK + 2 * CHUNK states are held, never all L of them. When no
backward will follow (inference mode, no grad, or no input needing one), the forward
skips the checkpoints and what it would save for the backward, and on the CPU it runs
as one fused C++ loop when that can be built (cpu_fused.py; `inference_path`).

Which implementation runs is decided in one place, `scan_path`: on CUDA the fused
kernel of ``mamba_ssm`` when it is installed, else this package's Triton kernels
(triton_scan.py) when triton is importable, else the plain PyTorch code here. The
choice is logged once per path and device type; training records it in an M1
checkpoint's smva_run.json (`scan_path`).
"""

import importlib.util
import logging

import torch
import torch.nn.functional as F
from torch.autograd.function import once_differentiable

from . import cpu_fused

try:
    from mamba_ssm.ops.selective_scan_interface import selective_scan_fn as _mamba_ssm_scan
except ImportError:
    _mamba_ssm_scan = None

log = logging.getLogger(__name__)
PATHS = ("mamba_ssm", "triton", "torch")
_forced_path: str | None = None
_logged: set[tuple[str, str]] = set()
# False makes the plain PyTorch path run its training forward (checkpoints and all) even when no
# backward follows: benchmarks time the inference forward against it.
INFERENCE_FORWARD = True

# Steps between state checkpoints (5 to 13 measured equally fast at L = 50).
CHUNK = 10


def available_paths(device) -> list[str]:
    """The scan implementations usable for tensors on `device`, preferred first."""
    if torch.device(device).type != "cuda":
        return ["torch"]
    paths = ["mamba_ssm"] if _mamba_ssm_scan is not None else []
    if importlib.util.find_spec("triton") is not None:
        paths.append("triton")
    return [*paths, "torch"]


def scan_path(device) -> str:
    """The implementation `selective_scan` uses on `device`: "mamba_ssm", "triton" or "torch".

    The first of `available_paths(device)`, unless `set_scan_path` chose one.
    """
    paths = available_paths(device)
    if _forced_path is None:
        return paths[0]
    if _forced_path not in paths:
        raise ValueError(
            f"selective scan path {_forced_path!r} is not available on {device} (available: {', '.join(paths)})"
        )
    return _forced_path


def inference_path(device) -> str:
    """What a forward with no backward runs on `device`: "cpp" (the fused CPU loop) or scan_path(device)."""
    path = scan_path(device)
    fused = path == "torch" and torch.device(device).type == "cpu" and cpu_fused.ENABLED and cpu_fused.available()
    return "cpp" if fused else path


def set_scan_path(name: str | None) -> None:
    """Force one implementation (benchmarks compare them in one process); None restores the automatic choice."""
    global _forced_path
    if name is not None and name not in PATHS:
        raise ValueError(f"unknown selective scan path {name!r} (one of {', '.join(PATHS)})")
    _forced_path = name


def selective_scan(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=False):
    """Selective scan over the time axis.

    Shapes: u, delta, z (batch, L, d_inner); A (d_inner, d_state); B, C (batch, L, d_state);
    D, delta_bias (d_inner,). Arguments follow ``mamba_ssm``'s ``selective_scan_fn``
    (``delta_bias`` is added before the optional softplus), but tensors are (batch, L, .)
    as the linear layers produce them. Computes in float32 (on the PyTorch path float64
    stays float64) with autocast off, and returns u's dtype, shape (batch, L, d_inner).
    """
    path = scan_path(u.device)
    if (path, u.device.type) not in _logged:
        _logged.add((path, u.device.type))
        fused = " (a forward with no backward: the fused C++ loop)" if inference_path(u.device) == "cpp" else ""
        log.info("selective scan on %s: %s%s", u.device.type, path, fused)
    if path == "triton":
        # Imported on first use: importing triton is slow, and its interpreter is chosen at import.
        from .triton_scan import selective_scan_triton

        return selective_scan_triton(u, delta, A, B, C, D, z, delta_bias, delta_softplus)
    if path == "mamba_ssm":
        # mamba_ssm wants (batch, channels, L); it returns u's dtype.
        y = _mamba_ssm_scan(
            u.transpose(1, 2),
            delta.transpose(1, 2),
            A.float(),
            B.transpose(1, 2),
            C.transpose(1, 2),
            None if D is None else D.float(),
            None if z is None else z.transpose(1, 2),
            None if delta_bias is None else delta_bias.float(),
            delta_softplus,
        )
        return y.transpose(1, 2)

    if INFERENCE_FORWARD and cpu_fused.applies(u, delta, A, B, C):
        return cpu_fused.selective_scan_cpu(u, delta, A, B, C, D, z, delta_bias, delta_softplus)
    dtype = torch.promote_types(u.dtype, torch.float32)
    with torch.autocast(u.device.type, enabled=False):
        x = u.to(dtype)
        delta = delta.to(dtype)
        if delta_bias is not None:
            delta = delta + delta_bias.to(dtype)
        if delta_softplus:
            delta = F.softplus(delta)
        # Time-major inside the scan so every per-step slice is contiguous.
        tm = lambda t: t.to(dtype).transpose(0, 1).contiguous()
        args = tm(x), tm(delta), A.to(dtype), tm(B), tm(C)
        needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in (u, delta, A, B, C))
        if needs_grad or not INFERENCE_FORWARD:
            y = _SelectiveScan.apply(*args)
        else:  # no backward will follow: no checkpoints, nothing saved
            y = _scan_forward(*args)[0]
        y = y.transpose(0, 1)
        if D is not None:
            y = y + x * D.to(dtype)
        if z is not None:
            y = y * F.silu(z.to(dtype))
    return y.to(u.dtype)


def _scan_forward(u, delta, A, B, C, ckpt=None):
    """Time-major forward: y (L, b, d), du = delta * u and At = A^T; fills ckpt[c] = h_{c * CHUNK - 1} if given."""
    L, b, d = u.shape
    n = A.shape[1]
    At = A.t().contiguous()  # (n, d): broadcasts against the (b, n, d) state
    du = delta * u
    Bx, dux, deltax, Cx = B.unsqueeze(-1), du.unsqueeze(2), delta.unsqueeze(2), C.unsqueeze(2)
    h = u.new_zeros(b, n, d)
    dA = torch.empty_like(h)
    y = u.new_empty(L, b, d)
    for t in range(L):
        if ckpt is not None and t % CHUNK == 0:
            ckpt[t // CHUNK].copy_(h)
        # One step at a time keeps h and dA cache resident.
        torch.mul(deltax[t], At, out=dA).exp_()
        h.mul_(dA).addcmul_(Bx[t], dux[t])
        torch.bmm(Cx[t], h, out=y[t].unsqueeze(1))
    return y, du, At


def _chunk_states(h0, At, delta, du, B, dA, H):
    """For one chunk of steps k: dA[k] = exp(delta_k A), H[0] = h0, H[k+1] = h_k."""
    torch.mul(delta.unsqueeze(2), At, out=dA).exp_()
    H[0].copy_(h0)
    Bx, dux = B.unsqueeze(-1), du.unsqueeze(2)
    for k in range(delta.shape[0]):
        torch.mul(H[k], dA[k], out=H[k + 1]).addcmul_(Bx[k], dux[k])


class _SelectiveScan(torch.autograd.Function):
    """Core scan, time-major: u, delta (L, b, d); A (d, n); B, C (L, b, n) -> y (L, b, d)."""

    @staticmethod
    def forward(ctx, u, delta, A, B, C):
        L, b, d = u.shape
        ckpt = u.new_empty((L + CHUNK - 1) // CHUNK, b, A.shape[1], d)
        y, du, At = _scan_forward(u, delta, A, B, C, ckpt)
        ctx.save_for_backward(u, delta, du, At, B, C, ckpt)
        return y

    @staticmethod
    @once_differentiable  # the backward is written with in-place ops, not differentiable itself
    def backward(ctx, dy):
        u, delta, du, At, B, C, ckpt = ctx.saved_tensors
        L, b, d = u.shape
        n = At.shape[0]
        with torch.autocast(u.device.type, enabled=False):
            dy = dy.to(u.dtype).contiguous()
            ddu, ddelta = torch.empty_like(u), torch.empty_like(u)  # grads wrt du = delta * u, and delta
            dB, dC = torch.empty_like(B), torch.empty_like(C)
            dh = u.new_zeros(b, n, d)
            dA_acc = torch.zeros_like(dh)  # sum over t of dL/d(delta_t A) * delta_t, per batch item
            m = min(CHUNK, L)
            dA, H = u.new_empty(m, b, n, d), u.new_empty(m + 1, b, n, d)
            Cx, dyx, dux = C.unsqueeze(-1), dy.unsqueeze(2), du.unsqueeze(-1)
            Bx, deltax = B.unsqueeze(2), delta.unsqueeze(2)
            for c in reversed(range(ckpt.shape[0])):
                s = c * CHUNK
                m = min(CHUNK, L - s)
                _chunk_states(ckpt[c], At, delta[s : s + m], du[s : s + m], B[s : s + m], dA[:m], H[: m + 1])
                # dC_t = sum_d h_t * dy_t, for the whole chunk in one batched matmul.
                torch.bmm(
                    H[1 : m + 1].view(m * b, n, d), dy[s : s + m].view(m * b, d, 1), out=dC[s : s + m].view(m * b, n, 1)
                )
                for k in reversed(range(m)):
                    t = s + k
                    dh.addcmul_(Cx[t], dyx[t])  # dh is now dL/dh_t
                    torch.bmm(dh, dux[t], out=dB[t].unsqueeze(-1))
                    torch.bmm(Bx[t], dh, out=ddu[t].unsqueeze(1))
                    dh.mul_(dA[k])  # the part of dL/dh_{t-1} that flows through h_t
                    # g = dL/d(delta_t A); h_t's slot is free now, so g lives there.
                    g = torch.mul(dh, H[k], out=H[k + 1])
                    dA_acc.addcmul_(g, deltax[t])
                # delta's gradient through exp(delta A): sum_n g * A.
                torch.sum(H[1 : m + 1].mul_(At), 2, out=ddelta[s : s + m])
            ddelta.addcmul_(ddu, u)  # ... plus through du = delta * u
            return ddu.mul_(delta), ddelta, dA_acc.sum(0).t(), dB, dC
