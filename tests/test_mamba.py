"""Mamba-1 block and selective scan: float64 references, gradients, init, causality,
autocast, CUDA dispatch and state-dict interchange with transformers' MambaMixer."""

import importlib.util

import pytest
import torch
import torch.nn.functional as F
from helpers.scan_refs import assert_close, ref_scan, scan_grads, scan_inputs

from smolmamba_cli.policies.smolmamba import cpu_fused
from smolmamba_cli.policies.smolmamba import selective_scan as scan_mod
from smolmamba_cli.policies.smolmamba.interchange import transformers_mixer
from smolmamba_cli.policies.smolmamba.mamba import Mamba
from smolmamba_cli.policies.smolmamba.selective_scan import CHUNK, selective_scan

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")


@pytest.fixture(autouse=True)
def automatic_scan_path():
    """Tests may force a scan path; each one starts and ends with the automatic choice."""
    scan_mod.set_scan_path(None)
    yield
    scan_mod.set_scan_path(None)


def ref_block(p, u, d_state, d_conv):
    """Float64 Mamba block from a dict of parameters named as in the state dict."""
    L = u.shape[1]
    d_inner = p["D"].shape[0]
    x, z = (u @ p["in_proj.weight"].T).chunk(2, dim=-1)
    x = F.conv1d(x.transpose(1, 2), p["conv1d.weight"], p["conv1d.bias"], padding=d_conv - 1, groups=d_inner)
    x = F.silu(x[..., :L].transpose(1, 2))
    dt_rank = p["dt_proj.weight"].shape[1]
    dt, B, C = (x @ p["x_proj.weight"].T).split([dt_rank, d_state, d_state], dim=-1)
    y = ref_scan(x, dt @ p["dt_proj.weight"].T, -torch.exp(p["A_log"]), B, C, p["D"], z, p["dt_proj.bias"])
    return y @ p["out_proj.weight"].T


def ours(**kw):
    return selective_scan(**kw, delta_softplus=True)


@pytest.mark.parametrize("L", [1, CHUNK, 2 * CHUNK + 3])
def test_scan_matches_float64_reference(L):
    inputs = scan_inputs(2, L, 12, 5)
    grad_out = torch.randn(2, L, 12)
    y, grads = scan_grads(ours, inputs, grad_out)
    y_ref, grads_ref = scan_grads(ref_scan, {k: v.double() for k, v in inputs.items()}, grad_out)
    assert y.dtype == torch.float32
    assert_close(y, y_ref)
    for name in inputs:
        assert_close(grads[name], grads_ref[name])


def test_scan_gradcheck_float64():
    inputs = scan_inputs(2, CHUNK + 3, 4, 3, dtype=torch.float64)
    names = list(inputs)
    fn = lambda *args: ours(**dict(zip(names, args)))
    assert torch.autograd.gradcheck(fn, [inputs[k].requires_grad_() for k in names])


def test_param_count_and_shapes():
    m = Mamba(720)
    assert m.dt_rank == 45 and m.d_inner == 1440
    assert sum(p.numel() for p in m.parameters()) == 3_319_200
    shapes = {k: tuple(v.shape) for k, v in m.state_dict().items()}
    assert shapes == {
        "A_log": (1440, 16),
        "D": (1440,),
        "in_proj.weight": (2880, 720),
        "conv1d.weight": (1440, 1, 4),
        "conv1d.bias": (1440,),
        "x_proj.weight": (77, 1440),
        "dt_proj.weight": (1440, 45),
        "dt_proj.bias": (1440,),
        "out_proj.weight": (720, 1440),
    }


def test_init():
    m = Mamba(64, dt_min=0.002, dt_max=0.05)
    assert torch.equal(m.A_log, torch.log(torch.arange(1, 17.0)).repeat(128, 1))
    assert torch.equal(m.D, torch.ones(128))
    assert m.A_log._no_weight_decay and m.D._no_weight_decay
    dt = F.softplus(m.dt_proj.bias)
    assert dt.min() >= 0.002 * (1 - 1e-4) and dt.max() <= 0.05 * (1 + 1e-4)
    assert m.dt_proj.weight.abs().max() <= m.dt_rank**-0.5
    const = Mamba(64, dt_init="constant", dt_scale=2.0)
    assert torch.all(const.dt_proj.weight == 2.0 * const.dt_rank**-0.5)


@pytest.mark.parametrize("L", [3, 2 * CHUNK + 3])
def test_block_matches_float64_reference(L):
    m = Mamba(32, d_state=8)
    with torch.no_grad():  # move D and A off their init so the test sees them
        m.D.normal_()
        m.A_log.add_(0.3 * torch.randn_like(m.A_log))
    u = torch.randn(2, L, 32)
    grad_out = torch.randn(2, L, 32)
    m(u).backward(grad_out)
    p = {k: v.detach().double().requires_grad_() for k, v in m.named_parameters()}
    u64 = u.double().requires_grad_()
    y_ref = ref_block(p, u64, m.d_state, m.d_conv)
    y_ref.backward(grad_out.double())
    assert_close(m(u), y_ref)
    for name, param in m.named_parameters():
        assert_close(param.grad, p[name].grad)


def test_causality():
    m = Mamba(32)
    u = torch.randn(2, 17, 32)
    j = 9
    v = u.clone()
    v[:, j] += torch.randn(2, 32)
    with torch.no_grad():
        y, w = m(u), m(v)
    torch.testing.assert_close(w[:, :j], y[:, :j], rtol=0, atol=1e-6)
    assert (w[:, j:] - y[:, j:]).abs().amax(dim=(0, 2)).min() > 1e-6


def test_bf16_autocast_cpu():
    m = Mamba(64)
    u = torch.randn(2, 23, 64, requires_grad=True)
    y32 = m(u)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        y16 = m(u)
    assert y16.dtype == torch.bfloat16
    assert torch.isfinite(y16).all()
    assert (y16.float() - y32).norm() <= 0.05 * y32.norm()
    y16.float().square().mean().backward()
    assert all(torch.isfinite(p.grad).all() for p in m.parameters())
    assert torch.isfinite(u.grad).all()


def test_bf16_parameters():
    m = Mamba(64, dtype=torch.bfloat16)
    assert m.in_proj.weight.dtype == torch.bfloat16
    assert m.A_log.dtype == m.D.dtype == torch.float32
    m32 = Mamba(64)
    m32.load_state_dict(m.state_dict())
    u = torch.randn(2, 23, 64)
    with torch.no_grad():
        y16, y32 = m(u.bfloat16()), m32(u)
    assert y16.dtype == torch.bfloat16
    assert (y16.float() - y32).norm() <= 0.05 * y32.norm()


def test_scan_bf16_inputs_return_bf16():
    inputs = {k: v.bfloat16() for k, v in scan_inputs(2, 13, 8, 4).items()}
    y = ours(**inputs)
    assert y.dtype == torch.bfloat16
    assert_close(y, ref_scan(**inputs), tol=1e-2)


@pytest.mark.parametrize("biases", [{}, {"bias": True, "conv_bias": False}])
def test_state_dict_loads_into_transformers_mixer(biases):
    m = Mamba(48, **biases)
    mixer = transformers_mixer(m)
    mixer.load_state_dict(m.state_dict())  # strict: same names and shapes
    u = torch.randn(2, 19, 48)
    with torch.no_grad():
        assert_close(m(u), mixer.slow_forward(u))


def test_transformers_mixer_state_dict_loads_into_ours():
    m = Mamba(48)
    mixer = transformers_mixer(m)
    with torch.no_grad():  # randomize everything, A_log and D included
        for p in mixer.parameters():
            p.copy_(p + 0.1 * torch.randn_like(p))
    m.load_state_dict(mixer.state_dict())
    u = torch.randn(2, 19, 48)
    with torch.no_grad():
        assert_close(m(u), mixer.slow_forward(u))


def test_inference_forward_matches_training_forward(monkeypatch):
    """The PyTorch scan's inference forward (no checkpoints) is its training forward, bit for bit; the
    fused C++ one is checked against the reference in test_cpu_fused.py."""
    monkeypatch.setattr(cpu_fused, "ENABLED", False)
    inputs = scan_inputs(2, 2 * CHUNK + 3, 12, 5)
    with torch.inference_mode():
        y = ours(**inputs)
    y_train = ours(**{k: v.clone().requires_grad_() for k, v in inputs.items()})
    torch.testing.assert_close(y, y_train.detach(), rtol=0, atol=0)


def test_block_inference_forward_matches_training_forward_on_large_inputs():
    """Inputs scaled by 1e3 put gate and conv inputs far below -88.7, where silu is -0: on the CPU the
    inference forward runs the fused C++ loops (when built), the training forward PyTorch's code."""
    torch.manual_seed(0)
    block = Mamba(32).eval()
    u = 1e3 * torch.randn(2, 17, 32)
    with torch.inference_mode():
        fused = block(u)
    trained = block(u).detach()
    assert trained.isfinite().all() and fused.isfinite().all()
    assert_close(fused, trained, tol=1e-5)


def test_scan_path_choice_and_override(monkeypatch, caplog):
    monkeypatch.setattr(scan_mod, "_logged", set())
    assert scan_mod.available_paths("cpu") == ["torch"] and scan_mod.scan_path("cpu") == "torch"
    monkeypatch.setattr(scan_mod, "_mamba_ssm_scan", object())
    assert scan_mod.available_paths("cuda")[0] == "mamba_ssm" and scan_mod.available_paths("cuda")[-1] == "torch"
    with pytest.raises(ValueError, match="unknown selective scan path 'cuda'"):
        scan_mod.set_scan_path("cuda")
    scan_mod.set_scan_path("triton")
    assert scan_mod.scan_path("cuda") == "triton"
    with pytest.raises(ValueError, match="'triton' is not available on cpu"):
        scan_mod.scan_path("cpu")
    scan_mod.set_scan_path(None)
    with caplog.at_level("INFO", logger=scan_mod.__name__):
        for _ in range(2):
            ours(**scan_inputs(1, 3, 4, 2))
    fused = " (a forward with no backward: the fused C++ loop)"
    assert [r.getMessage() for r in caplog.records] == [f"selective scan on cpu: torch{fused}"]  # once


@cuda
@pytest.mark.parametrize("L", [1, 2 * CHUNK + 3])
def test_plain_torch_scan_on_cuda_matches_cpu(L):
    scan_mod.set_scan_path("torch")  # our plain PyTorch code, not mamba_ssm's or triton's
    inputs = scan_inputs(2, L, 16, 4)
    grad_out = torch.randn(2, L, 16)
    y, grads = scan_grads(ours, inputs, grad_out)
    y_gpu, grads_gpu = scan_grads(ours, {k: v.cuda() for k, v in inputs.items()}, grad_out)
    assert_close(y_gpu.cpu(), y)
    for name in inputs:
        assert_close(grads_gpu[name].cpu(), grads[name])


@cuda
@pytest.mark.skipif(importlib.util.find_spec("triton") is None, reason="needs triton")
@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_triton_scan_on_cuda_matches_plain_torch(dtype):
    scan_mod.set_scan_path("triton")
    inputs = scan_inputs(3, 2 * CHUNK + 33, 40, 16)
    grad_out = torch.randn(3, 2 * CHUNK + 33, 40)
    y, grads = scan_grads(ours, {k: v.to(dtype) for k, v in inputs.items()}, grad_out)  # CPU: plain torch
    y_gpu, grads_gpu = scan_grads(ours, {k: v.to(dtype).cuda() for k, v in inputs.items()}, grad_out)
    with torch.inference_mode():
        y_infer = ours(**{k: v.to(dtype).cuda() for k, v in inputs.items()})
    tol = 1e-3 if dtype == torch.float32 else 2e-2
    assert y_gpu.dtype == dtype
    assert_close(y_gpu.cpu(), y, tol=tol)
    torch.testing.assert_close(y_infer, y_gpu.detach(), rtol=0, atol=0)
    for name in inputs:
        assert_close(grads_gpu[name].cpu(), grads[name], tol=tol)


@cuda
@pytest.mark.parametrize("path", ["torch", "triton"])
def test_block_bf16_autocast_cuda(path):
    if path == "triton" and importlib.util.find_spec("triton") is None:
        pytest.skip("needs triton")
    scan_mod.set_scan_path(path)
    m = Mamba(64, device="cuda")
    u = torch.randn(2, 23, 64, device="cuda")
    with torch.autocast("cuda", dtype=torch.bfloat16):
        y16 = m(u)
    assert y16.dtype == torch.bfloat16
    assert (y16.float() - m(u)).norm() <= 0.05 * m(u).norm()


@cuda
@pytest.mark.skipif(scan_mod._mamba_ssm_scan is None, reason="needs mamba_ssm")
def test_mamba_ssm_dispatch_matches_plain_torch():
    inputs = scan_inputs(2, 2 * CHUNK + 3, 16, 4)
    grad_out = torch.randn(2, 2 * CHUNK + 3, 16)
    y, grads = scan_grads(ours, inputs, grad_out)  # CPU: plain torch
    y_gpu, grads_gpu = scan_grads(ours, {k: v.cuda() for k, v in inputs.items()}, grad_out)  # CUDA: mamba_ssm
    assert_close(y_gpu.cpu(), y, tol=1e-3)
    for name in inputs:
        assert_close(grads_gpu[name].cpu(), grads[name], tol=1e-3)
