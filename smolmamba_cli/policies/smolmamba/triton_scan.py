"""Mamba-1 selective scan as two Triton kernels (forward and backward), for CUDA without ``mamba_ssm``.

Same arguments and numerics as ``selective_scan.selective_scan`` (float32 state and arithmetic,
inputs float32 or bfloat16, results in the inputs' dtypes). One program owns one batch item and
BLOCK_D channels, and walks the sequence in chunks of T steps. Within a chunk the recurrence::

    h_t = a_t * h_{t-1} + b_t,   a_t = exp(delta_t * A),   b_t = delta_t * u_t * B_t

is a parallel (associative) scan over pairs (a, b), combined as
(a1, b1) then (a2, b2) -> (a1 * a2, a2 * b1 + b2); the chunk's first state enters as
h_t = b-scan_t + a-scan_t * h_start. The forward stores h_start of every chunk (when a
backward will follow); the backward walks the chunks in reverse, recomputes each chunk's states
from its h_start, and runs the adjoint recurrence as a scan of the same form from the chunk's end::

    dh_t = C_t * dy_t + a_{t+1} * dh_{t+1}

Only B, C (reduced over channels), A, D and delta_bias (reduced over the batch) need sums across
programs: each program writes its partial sums and torch adds them up (deterministic, no atomics).

The kernels run on the CPU under Triton's interpreter (TRITON_INTERPRET=1 when this module is
imported), which is how the tests check them without a GPU.
"""

import torch
import triton
import triton.language as tl

T_CHUNK = 8  # steps per parallel scan: (T, BLOCK_D, BLOCK_N) tiles of 2,048 floats at d_state 16 fit in registers
BLOCK_D = 16


@triton.jit
def _combine(a1, b1, a2, b2):
    return a1 * a2, a2 * b1 + b2


@triton.jit
def _prefix_scan(a, b, T: tl.constexpr, BLOCK_D: tl.constexpr, BLOCK_N: tl.constexpr):
    """The scan of (T, BLOCK_D, BLOCK_N) tiles (a, b) along axis 0: at t, (a_0 * ... * a_t, h_t from h_{-1} = 0).
    Done on (T, BLOCK_D * BLOCK_N) views, the 2-D form that Triton's own scan tests cover."""
    a_scan, b_scan = tl.associative_scan(
        (tl.reshape(a, (T, BLOCK_D * BLOCK_N)), tl.reshape(b, (T, BLOCK_D * BLOCK_N))), 0, _combine
    )
    return tl.reshape(a_scan, (T, BLOCK_D, BLOCK_N)), tl.reshape(b_scan, (T, BLOCK_D, BLOCK_N))


@triton.jit
def _suffix_scan(a, b, T: tl.constexpr, BLOCK_D: tl.constexpr, BLOCK_N: tl.constexpr):
    """The scan of (a, b) along axis 0 from the end: at t, (a_t * a_{t+1} * ..., b_t + a_t * (b_{t+1} + ...)).
    Written with flips: for a combine that does not commute, what tl.associative_scan's reverse=True computes
    has differed between Triton's compiler and its interpreter (triton-lang/triton#4362)."""
    a_scan, b_scan = _prefix_scan(tl.flip(a, 0), tl.flip(b, 0), T, BLOCK_D, BLOCK_N)
    return tl.flip(a_scan, 0), tl.flip(b_scan, 0)


@triton.jit
def _softplus(x):
    # torch's softplus: linear above 20, else log1p(exp(x)); log1p(e) = log(w) * e / (w - 1) with
    # w = 1 + e is exact to rounding (the plain log(1 + e) loses e's low bits for small e).
    e = tl.exp(x)
    w = 1.0 + e
    log1p = tl.where(w == 1.0, e, tl.log(w) * e / (w - 1.0))
    return tl.where(x > 20.0, x, log1p)


@triton.jit
def _load_delta(ptrs, mask, bias, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr):
    """(raw, delta): delta's input plus bias, and the step size after the optional softplus (0 off the mask)."""
    raw = tl.load(ptrs, mask=mask, other=0.0).to(tl.float32)
    if HAS_BIAS:
        raw += bias[None, :]
    delta = raw
    if SOFTPLUS:
        delta = _softplus(raw)
    return raw, tl.where(mask, delta, 0.0)  # padded steps: a = 1, b = 0, the state passes through


@triton.jit
def _program(A_ptr, D_ptr, bias_ptr, DI, N, BLOCK_D: tl.constexpr, BLOCK_N: tl.constexpr):
    """This program's batch item, channels d, states n, masks, and its slices of A, D and delta_bias
    (D and delta_bias read from a stand-in tensor, and unused, when absent)."""
    b_idx = tl.program_id(0)
    d = tl.program_id(1) * BLOCK_D + tl.arange(0, BLOCK_D)
    n = tl.arange(0, BLOCK_N)
    dm = d < DI
    dn_mask = dm[:, None] & (n < N)[None, :]
    A = tl.load(A_ptr + d[:, None] * N + n[None, :], mask=dn_mask, other=0.0).to(tl.float32)
    Dv = tl.load(D_ptr + d, mask=dm, other=0.0).to(tl.float32)
    bias = tl.load(bias_ptr + d, mask=dm, other=0.0).to(tl.float32)
    return b_idx, d, n, dm, dn_mask, A, Dv, bias


@triton.jit
def _load_chunk(
    u_ptr, delta_ptr, B_ptr, C_ptr, bias, b_idx, t, d, n, L, DI, N, HAS_BIAS: tl.constexpr, SOFTPLUS: tl.constexpr
):
    """Offsets, masks and float32 tiles of steps t: u, delta's raw input and delta (T, BLOCK_D); B, C (T, BLOCK_N)."""
    tm = t < L
    x_off = (b_idx * L + t)[:, None] * DI + d[None, :]  # into (batch, L, d_inner)
    s_off = (b_idx * L + t)[:, None] * N + n[None, :]  # into (batch, L, d_state)
    x_mask, s_mask = tm[:, None] & (d < DI)[None, :], tm[:, None] & (n < N)[None, :]
    u = tl.load(u_ptr + x_off, mask=x_mask, other=0.0).to(tl.float32)
    raw, delta = _load_delta(delta_ptr + x_off, x_mask, bias, HAS_BIAS, SOFTPLUS)
    Bt = tl.load(B_ptr + s_off, mask=s_mask, other=0.0).to(tl.float32)
    Ct = tl.load(C_ptr + s_off, mask=s_mask, other=0.0).to(tl.float32)
    return x_off, s_off, x_mask, s_mask, u, raw, delta, Bt, Ct


@triton.jit
def _chunk_states(h_start, u, delta, A, Bt, T: tl.constexpr, BLOCK_D: tl.constexpr, BLOCK_N: tl.constexpr):
    """States h_t (T, BLOCK_D, BLOCK_N) of one chunk, and its b_t."""
    a = tl.exp(delta[:, :, None] * A[None, :, :])
    b = (delta * u)[:, :, None] * Bt[:, None, :]
    a_scan, b_scan = _prefix_scan(a, b, T, BLOCK_D, BLOCK_N)
    return b_scan + a_scan * h_start[None, :, :], b


@triton.jit
def _scan_fwd(
    u_ptr,
    delta_ptr,
    A_ptr,
    B_ptr,
    C_ptr,
    D_ptr,
    z_ptr,
    bias_ptr,
    y_ptr,
    hstart_ptr,
    L,
    DI,
    N,
    n_chunks,
    HAS_D: tl.constexpr,
    HAS_Z: tl.constexpr,
    HAS_BIAS: tl.constexpr,
    SOFTPLUS: tl.constexpr,
    SAVE_STATES: tl.constexpr,
    T: tl.constexpr,
    BLOCK_D: tl.constexpr,
    BLOCK_N: tl.constexpr,
):
    b_idx, d, n, _dm, dn_mask, A, Dv, bias = _program(A_ptr, D_ptr, bias_ptr, DI, N, BLOCK_D, BLOCK_N)
    rows = tl.arange(0, T)
    h = tl.zeros((BLOCK_D, BLOCK_N), tl.float32)
    for c in range(n_chunks):
        if SAVE_STATES:
            tl.store(hstart_ptr + ((b_idx * n_chunks + c) * DI + d[:, None]) * N + n[None, :], h, mask=dn_mask)
        t = c * T + rows
        x_off, _s_off, x_mask, _s_mask, u, _, delta, Bt, Ct = _load_chunk(
            u_ptr, delta_ptr, B_ptr, C_ptr, bias, b_idx, t, d, n, L, DI, N, HAS_BIAS, SOFTPLUS
        )
        hs, _ = _chunk_states(h, u, delta, A, Bt, T, BLOCK_D, BLOCK_N)
        y = tl.sum(hs * Ct[:, None, :], axis=2)
        if HAS_D:
            y += u * Dv[None, :]
        if HAS_Z:
            z = tl.load(z_ptr + x_off, mask=x_mask, other=0.0).to(tl.float32)
            y *= z * tl.sigmoid(z)
        tl.store(y_ptr + x_off, y.to(y_ptr.dtype.element_ty), mask=x_mask)
        h = tl.sum(tl.where((rows == T - 1)[:, None, None], hs, 0.0), axis=0)  # padded rows carry h_{L-1}


@triton.jit
def _scan_bwd(
    u_ptr,
    delta_ptr,
    A_ptr,
    B_ptr,
    C_ptr,
    D_ptr,
    z_ptr,
    bias_ptr,
    hstart_ptr,
    dy_ptr,
    du_ptr,
    ddelta_ptr,
    dz_ptr,
    dA_ptr,
    dB_ptr,
    dC_ptr,
    dD_ptr,
    dbias_ptr,
    L,
    DI,
    N,
    n_chunks,
    HAS_D: tl.constexpr,
    HAS_Z: tl.constexpr,
    HAS_BIAS: tl.constexpr,
    SOFTPLUS: tl.constexpr,
    T: tl.constexpr,
    BLOCK_D: tl.constexpr,
    BLOCK_N: tl.constexpr,
):
    b_idx, d, n, dm, dn_mask, A, Dv, bias = _program(A_ptr, D_ptr, bias_ptr, DI, N, BLOCK_D, BLOCK_N)
    rows = tl.arange(0, T)
    dh_next = tl.zeros((BLOCK_D, BLOCK_N), tl.float32)  # dL/dh at the first step of the next chunk
    dA_acc = tl.zeros((BLOCK_D, BLOCK_N), tl.float32)
    dD_acc = tl.zeros((BLOCK_D,), tl.float32)
    dbias_acc = tl.zeros((BLOCK_D,), tl.float32)
    # Partial sums over this program's channels: dB, dC are (d-blocks, batch, L, d_state).
    part = tl.program_id(1) * tl.num_programs(0) + b_idx
    for i in range(n_chunks):
        c = n_chunks - 1 - i
        t = c * T + rows
        x_off, _s_off, x_mask, s_mask, u, raw, delta, Bt, Ct = _load_chunk(
            u_ptr, delta_ptr, B_ptr, C_ptr, bias, b_idx, t, d, n, L, DI, N, HAS_BIAS, SOFTPLUS
        )
        h_start = tl.load(
            hstart_ptr + ((b_idx * n_chunks + c) * DI + d[:, None]) * N + n[None, :], mask=dn_mask, other=0.0
        )
        hs, bu = _chunk_states(h_start, u, delta, A, Bt, T, BLOCK_D, BLOCK_N)

        g = tl.load(dy_ptr + x_off, mask=x_mask, other=0.0).to(tl.float32)  # dL/dy (0 on padded rows)
        if HAS_Z:
            z = tl.load(z_ptr + x_off, mask=x_mask, other=0.0).to(tl.float32)
            sz = tl.sigmoid(z)
            y = tl.sum(hs * Ct[:, None, :], axis=2)
            if HAS_D:
                y += u * Dv[None, :]
            tl.store(dz_ptr + x_off, (g * y * sz * (1.0 + z * (1.0 - sz))).to(dz_ptr.dtype.element_ty), mask=x_mask)
            g *= z * sz  # now dL/d(scan output + D * u)

        # Adjoint recurrence, with a_{t+1} read one step ahead (0 past the end).
        x_off_next = x_off + DI
        tm_next = t + 1 < L
        _, delta_next = _load_delta(delta_ptr + x_off_next, tm_next[:, None] & dm[None, :], bias, HAS_BIAS, SOFTPLUS)
        a_next = tl.where(tm_next[:, None, None], tl.exp(delta_next[:, :, None] * A[None, :, :]), 0.0)
        p_scan, g_scan = _suffix_scan(a_next, Ct[:, None, :] * g[:, :, None], T, BLOCK_D, BLOCK_N)
        dh = g_scan + p_scan * dh_next[None, :, :]
        dh_next = tl.sum(tl.where((rows == 0)[:, None, None], dh, 0.0), axis=0)

        ddu = tl.sum(dh * Bt[:, None, :], axis=2)  # dL/d(delta_t * u_t)
        g_dA = dh * (hs - bu)  # dL/d(delta_t * A) = dh_t * a_t * h_{t-1}, and a_t * h_{t-1} = h_t - b_t
        ddelta = ddu * u + tl.sum(g_dA * A[None, :, :], axis=2)
        du = ddu * delta
        dA_acc += tl.sum(g_dA * delta[:, :, None], axis=0)
        if HAS_D:
            du += g * Dv[None, :]
            dD_acc += tl.sum(g * u, axis=0)
        if SOFTPLUS:
            ddelta *= tl.where(raw > 20.0, 1.0, tl.sigmoid(raw))
        if HAS_BIAS:
            dbias_acc += tl.sum(tl.where(x_mask, ddelta, 0.0), axis=0)
        tl.store(du_ptr + x_off, du.to(du_ptr.dtype.element_ty), mask=x_mask)
        tl.store(ddelta_ptr + x_off, ddelta.to(ddelta_ptr.dtype.element_ty), mask=x_mask)
        p_off = (part * L + t)[:, None] * N + n[None, :]
        tl.store(dB_ptr + p_off, tl.sum(dh * (delta * u)[:, :, None], axis=1), mask=s_mask)
        tl.store(dC_ptr + p_off, tl.sum(hs * g[:, :, None], axis=1), mask=s_mask)
    tl.store(dA_ptr + (b_idx * DI + d[:, None]) * N + n[None, :], dA_acc, mask=dn_mask)
    if HAS_D:
        tl.store(dD_ptr + b_idx * DI + d, dD_acc, mask=dm)
    if HAS_BIAS:
        tl.store(dbias_ptr + b_idx * DI + d, dbias_acc, mask=dm)


def _layout(L, d_state):
    """(steps per chunk, chunks, channels per program, padded d_state); tl.arange wants powers of 2."""
    T = min(T_CHUNK, triton.next_power_of_2(L))
    return T, triton.cdiv(L, T), BLOCK_D, triton.next_power_of_2(d_state)


def _launch(kernel, inputs, delta_softplus, own, **constexprs):
    """Run `kernel` on (batch, channel block) programs with what both kernels take: the inputs (u, delta, A,
    B, C, D, z, delta_bias; u stands in, unused, for an absent D, z or delta_bias), the kernel's own pointers,
    the sizes and the flags."""
    u, delta, A, B, C, D, z, delta_bias = inputs
    batch, L, d_inner = u.shape
    d_state = A.shape[1]
    T, n_chunks, block_d, block_n = _layout(L, d_state)
    kernel[(batch, triton.cdiv(d_inner, block_d))](
        u,
        delta,
        A,
        B,
        C,
        *(u if t is None else t for t in (D, z, delta_bias)),
        *own,
        L,
        d_inner,
        d_state,
        n_chunks,
        HAS_D=D is not None,
        HAS_Z=z is not None,
        HAS_BIAS=delta_bias is not None,
        SOFTPLUS=bool(delta_softplus),
        T=T,
        BLOCK_D=block_d,
        BLOCK_N=block_n,
        **constexprs,
    )


def _forward(u, delta, A, B, C, D, z, delta_bias, delta_softplus, save_states):
    batch, L, d_inner = u.shape
    d_state = A.shape[1]
    _, n_chunks, _, _ = _layout(L, d_state)
    y = torch.empty_like(u)
    h_start = (
        u.new_empty((batch, n_chunks, d_inner, d_state), dtype=torch.float32) if save_states else y
    )  # unused placeholder when no backward follows
    _launch(_scan_fwd, (u, delta, A, B, C, D, z, delta_bias), delta_softplus, (y, h_start), SAVE_STATES=save_states)
    return y, h_start


class _TritonScan(torch.autograd.Function):
    @staticmethod
    def forward(ctx, u, delta, A, B, C, D, z, delta_bias, delta_softplus):
        y, h_start = _forward(u, delta, A, B, C, D, z, delta_bias, delta_softplus, save_states=True)
        ctx.delta_softplus = delta_softplus
        ctx.save_for_backward(u, delta, A, B, C, D, z, delta_bias, h_start)
        return y

    @staticmethod
    def backward(ctx, dy):
        u, delta, A, B, C, D, z, delta_bias, h_start = ctx.saved_tensors
        batch, L, d_inner = u.shape
        d_state = A.shape[1]
        d_blocks = triton.cdiv(d_inner, _layout(L, d_state)[2])
        f32 = {"dtype": torch.float32, "device": u.device}
        du, ddelta = torch.empty_like(u), torch.empty_like(delta)
        dz = torch.empty_like(z) if z is not None else None
        dA = torch.empty(batch, d_inner, d_state, **f32)
        dB, dC = (torch.empty(d_blocks, batch, L, d_state, **f32) for _ in range(2))
        dD = torch.empty(batch, d_inner, **f32) if D is not None else None
        dbias = torch.empty(batch, d_inner, **f32) if delta_bias is not None else None
        own = (h_start, dy.contiguous(), du, ddelta, du if dz is None else dz, dA, dB, dC)
        own += (dA if dD is None else dD, dA if dbias is None else dbias)  # stand-ins for absent outputs, unused
        _launch(_scan_bwd, (u, delta, A, B, C, D, z, delta_bias), ctx.delta_softplus, own)
        sum0 = lambda t, like: None if t is None else t.sum(0).to(like.dtype)
        return (du, ddelta, sum0(dA, A), sum0(dB, B), sum0(dC, C), sum0(dD, D), dz, sum0(dbias, delta_bias), None)


def selective_scan_triton(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=False):
    """``selective_scan`` through the Triton kernels; tensors (batch, L, .) as there, returns u's dtype.

    Without a backward to follow (no grad mode, or no input needs a gradient), the forward skips
    storing the chunk states.
    """
    u, delta, B, C = (t.contiguous() for t in (u, delta, B, C))
    z = None if z is None else z.contiguous()
    A = A.float().contiguous()
    D = None if D is None else D.float().contiguous()
    delta_bias = None if delta_bias is None else delta_bias.float().contiguous()
    tensors = [t for t in (u, delta, A, B, C, D, z, delta_bias) if t is not None]
    if torch.is_grad_enabled() and any(t.requires_grad for t in tensors):
        return _TritonScan.apply(u, delta, A, B, C, D, z, delta_bias, delta_softplus)
    return _forward(u, delta, A, B, C, D, z, delta_bias, delta_softplus, save_states=False)[0]
