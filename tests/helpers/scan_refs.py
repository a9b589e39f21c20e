"""The selective scan's reference and inputs (test_mamba, test_cpu_fused, test_triton_scan)."""


def ref_scan(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=True):
    """Sequential float64 reference of the selective scan: one position at a time, straight from the recurrence."""
    import torch
    import torch.nn.functional as F

    u, delta, A, B, C = (t.double() for t in (u, delta, A, B, C))
    if delta_bias is not None:
        delta = delta + delta_bias.double()
    if delta_softplus:
        delta = F.softplus(delta)
    h = u.new_zeros(u.shape[0], u.shape[2], A.shape[1])
    ys = []
    for t in range(u.shape[1]):
        dt = delta[:, t, :, None]
        h = torch.exp(dt * A) * h + dt * B[:, t, None, :] * u[:, t, :, None]
        ys.append((h * C[:, t, None, :]).sum(-1))
    y = torch.stack(ys, dim=1)
    if D is not None:
        y = y + u * D.double()
    return y if z is None else y * F.silu(z.double())


def assert_close(actual, expected, tol=1e-4):
    """Max error relative to the reference's largest entry: robust for any random draw."""
    err = (actual.double() - expected.double()).abs().max().item()
    assert err <= tol * expected.abs().max().item() + 1e-7, f"max error {err:.3g}"


def scan_inputs(b, L, d, n, device="cpu", dtype=None):
    """Random scan inputs in realistic ranges (delta_bias ~ inverse softplus of 0.001..0.1)."""
    import torch

    kw = {"device": device, "dtype": dtype or torch.float32}
    return {
        "u": torch.randn(b, L, d, **kw),
        "delta": 0.5 * torch.randn(b, L, d, **kw),
        "A": -torch.rand(d, n, **kw) * n - 0.5,
        "B": torch.randn(b, L, n, **kw),
        "C": torch.randn(b, L, n, **kw),
        "D": torch.randn(d, **kw),
        "z": torch.randn(b, L, d, **kw),
        "delta_bias": torch.empty(d, **kw).uniform_(-7.0, -2.0),
    }


def scan_grads(fn, inputs, grad_out):
    """(output, gradient of each input) of fn(**inputs) for the output gradient grad_out."""
    inputs = {k: v.detach().clone().requires_grad_() for k, v in inputs.items()}
    y = fn(**inputs)
    y.backward(grad_out.to(y))
    return y, {k: v.grad for k, v in inputs.items()}
