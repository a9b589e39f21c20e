"""The fused C++ inference forward of the selective scan on the CPU (cpu_fused.cpp) against the float64
reference, in every combination of its options, layouts and dtypes; and where it is (and is not) used."""

import platform
import re
from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from helpers.scan_refs import assert_close, ref_scan, scan_inputs

from smolmamba_cli.policies.smolmamba import cpu_fused
from smolmamba_cli.policies.smolmamba import selective_scan as scan_mod
from smolmamba_cli.policies.smolmamba.mamba import Mamba
from smolmamba_cli.policies.smolmamba.selective_scan import CHUNK, selective_scan


def test_the_kernel_builds_here():
    # `make setup` installs the compiler and ninja, so the kernel must build wherever the suite runs.
    assert cpu_fused.available(), "make setup installs g++ and ninja-build; see the log for the build error"
    assert scan_mod.inference_path("cpu") == "cpp"
    # built for this CPU (-march=native) and these flags: the name carries a tag of both
    assert cpu_fused.extension().__name__ == f"smva_cpu_fused_{cpu_fused._build_tag()}"


def test_a_changed_flag_set_gets_its_own_build(monkeypatch):
    """torch's extension cache is keyed by name: a build cached under other flags must not be loaded."""
    tag = cpu_fused._build_tag()
    monkeypatch.setattr(cpu_fused, "CFLAGS", tuple(f for f in cpu_fused.CFLAGS if f != "-fno-finite-math-only"))
    assert cpu_fused._build_tag() != tag
    monkeypatch.setattr(cpu_fused, "CFLAGS", (*cpu_fused.CFLAGS, "-fno-finite-math-only"))
    monkeypatch.setattr(cpu_fused, "LDFLAGS", ())
    assert cpu_fused._build_tag() != tag


def test_a_build_killed_midway_does_not_stop_the_next_one(tmp_path, monkeypatch):
    """torch's lock file left by a killed build is cleared, under the build's flock, which is held while torch
    builds (another process's build waits for it) and is free again after."""
    import fcntl

    monkeypatch.setenv("TORCH_EXTENSIONS_DIR", str(tmp_path))
    name = f"smva_cpu_fused_{cpu_fused._build_tag()}"
    directory = cpu_fused.build_directory(name)
    directory.mkdir()
    (directory / "lock").touch()  # what a SIGKILL'd build leaves: torch's FileBaton would wait on it for good
    seen = {}

    def held() -> bool:
        with open(directory / "smva-build.flock") as other:  # another open file: as another process sees it
            try:
                fcntl.flock(other, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return True
            fcntl.flock(other, fcntl.LOCK_UN)
            return False

    def load(name_, sources, build_directory, **flags):
        seen.update(name=name_, directory=build_directory, lock=(directory / "lock").exists(), held=held())
        return "built"

    monkeypatch.setattr(torch.utils.cpp_extension, "load", load)
    monkeypatch.setattr(torch.utils.cpp_extension, "is_ninja_available", lambda: True)
    assert cpu_fused.extension.__wrapped__() == "built"
    assert seen == {"name": name, "directory": str(directory), "lock": False, "held": True}
    assert not held()


def test_two_checkouts_build_apart(monkeypatch, tmp_path):
    """ninja's build file names the source by its path: one directory for two checkouts would rebuild in turn."""
    tag = cpu_fused._build_tag()
    monkeypatch.setattr(cpu_fused, "SOURCE", tmp_path / "cpu_fused.cpp")
    assert cpu_fused._build_tag() != tag


@pytest.mark.skipif(platform.machine() != "x86_64", reason="libmvec's variants are declared for x86_64")
def test_the_loops_call_the_vector_exp_and_log1p():
    """Without finite-math, glibc's headers no longer declare libmvec's functions; the .cpp does."""
    built = Path(cpu_fused.extension().__file__).read_bytes()
    assert re.search(rb"_ZGV\w+_expf", built) and re.search(rb"_ZGV\w+_log1pf", built)


# Where silu and softplus saturate (exp(88.7) is float32's largest), beyond, far beyond, and denormals.
EXTREMES = [1e4, -1e4, 100.0, -100.0, 89.0, -89.0, 88.0, -88.0, 20.5, -20.5, 0.0, 1e-40, -1e-40, 1.0, -1.0]


def _spread(b: int, L: int, d: int, shift: int) -> torch.Tensor:
    """(b, L, d) cycling through EXTREMES, so each value meets every vector lane and step."""
    i = torch.arange(b * L * d).view(b, L, d)
    return torch.tensor(EXTREMES)[(i * (shift + 1) + shift) % len(EXTREMES)]


def assert_each_close(actual, expected):
    """Entry by entry (a NaN fails), relative, with an absolute floor below the largest entry's 1e-6."""
    atol = 1e-6 * expected.abs().max().item()
    torch.testing.assert_close(actual.double(), expected.double(), rtol=1e-4, atol=atol)


@pytest.mark.parametrize("softplus", [True, False])
def test_fused_scan_at_extreme_values_matches_pytorch(softplus):
    """Gate z and step delta (through softplus, or as given) at EXTREMES; u and B moderate."""
    b, L, d, n = 2, 11, 40, 4
    inputs = scan_inputs(b, L, d, n)
    inputs["z"] = _spread(b, L, d, 0)
    inputs["delta"] = _spread(b, L, d, 1) if softplus else _spread(b, L, d, 1).abs()
    inputs["delta_bias"] = torch.zeros(d)
    y = cpu_fused.selective_scan_cpu(**inputs, delta_softplus=softplus)
    assert_each_close(y, ref_scan(**inputs, delta_softplus=softplus))
    u_extreme = {**inputs, "u": _spread(b, L, d, 2), "z": None}  # the D skip and the state at them too
    y = cpu_fused.selective_scan_cpu(**u_extreme, delta_softplus=softplus)
    assert_each_close(y, ref_scan(**u_extreme, delta_softplus=softplus))


@pytest.mark.parametrize("weights", ["last tap", "random"])
def test_fused_conv_silu_at_extreme_values_matches_pytorch(weights):
    b, L, d, K = 2, 9, 40, 4
    conv = torch.nn.Conv1d(d, d, K, groups=d, padding=K - 1)
    with torch.no_grad():
        if weights == "last tap":  # the conv passes x through: silu at EXTREMES exactly
            conv.weight.zero_()
            conv.weight[:, :, -1] = 1.0
            conv.bias.zero_()
    x = _spread(b, L, d, 3)
    y = cpu_fused.conv_silu_cpu(x, conv.weight, conv.bias)
    with torch.no_grad():
        ref = F.silu(conv(x.transpose(1, 2))[..., :L].transpose(1, 2))
    assert_each_close(y, ref)


@pytest.mark.parametrize("L", [1, CHUNK + 3, 50])
@pytest.mark.parametrize("optional", [(), ("D",), ("z",), ("delta_bias",), ("D", "z", "delta_bias")])
@pytest.mark.parametrize("softplus", [True, False])
def test_fused_scan_matches_float64_reference(L, optional, softplus):
    inputs = scan_inputs(3, L, 40, 6)  # d_inner 40: not a multiple of the vector width
    if not softplus:
        inputs["delta"] = inputs["delta"].abs() * 0.1  # step sizes as softplus would give
        inputs["delta_bias"] = inputs["delta_bias"].abs() * 0.01
    kept = {k: v for k, v in inputs.items() if k in ("u", "delta", "A", "B", "C", *optional)}
    y = cpu_fused.selective_scan_cpu(**kept, delta_softplus=softplus)
    assert y.dtype == torch.float32 and y.shape == (3, L, 40)
    assert_close(y, ref_scan(**kept, delta_softplus=softplus))


def test_selective_scan_takes_it_only_when_no_backward_follows(monkeypatch):
    inputs = scan_inputs(2, 2 * CHUNK + 3, 12, 5)
    calls = []
    real = cpu_fused.selective_scan_cpu
    monkeypatch.setattr(cpu_fused, "selective_scan_cpu", lambda *a, **k: calls.append(1) or real(*a, **k))
    with torch.inference_mode():
        fused = selective_scan(**inputs, delta_softplus=True)
    assert calls == [1]
    trained = selective_scan(**{k: v.clone().requires_grad_() for k, v in inputs.items()}, delta_softplus=True)
    assert calls == [1] and trained.requires_grad  # the PyTorch scan, which has the backward
    with torch.no_grad():
        selective_scan(**{k: v.double() for k, v in inputs.items()}, delta_softplus=True)
    assert calls == [1]  # float64 stays on the PyTorch path, in float64
    assert_close(fused, trained.detach(), tol=1e-5)


def test_views_and_bf16_as_the_block_passes_them():
    """B and C come from a split and z from a chunk (strided views); bf16 inputs give bf16 back."""
    b, L, d, n = 2, 20, 24, 4
    g = torch.Generator().manual_seed(0)
    xz = torch.randn(b, L, 2 * d, generator=g)
    u, z = xz.chunk(2, dim=-1)
    dbc = torch.randn(b, L, d + 2 * n, generator=g)
    delta, B, C = dbc.split([d, n, n], dim=-1)
    A = -torch.rand(d, n, generator=g) - 0.5
    kw = {"D": torch.randn(d, generator=g), "delta_bias": torch.full((d,), -3.0)}
    y = cpu_fused.selective_scan_cpu(u, delta, A, B, C, z=z, delta_softplus=True, **kw)
    assert_close(y, ref_scan(u, delta, A, B, C, z=z, **kw))
    args = [t.bfloat16() for t in (u, delta, A, B, C)]
    y16 = cpu_fused.selective_scan_cpu(*args, z=z.bfloat16(), delta_softplus=True, **kw)
    assert y16.dtype == torch.bfloat16
    assert_close(y16, ref_scan(*args, z=z.bfloat16(), **kw), tol=1e-2)


def test_each_batch_item_is_computed_alone():
    """Common random numbers need a rollout's actions not to depend on what else is in the batch."""
    inputs = scan_inputs(4, 50, 64, 8)
    together = cpu_fused.selective_scan_cpu(**inputs, delta_softplus=True)
    for i in range(4):
        alone = {k: v[i : i + 1] if v.dim() == 3 else v for k, v in inputs.items()}
        assert torch.equal(cpu_fused.selective_scan_cpu(**alone, delta_softplus=True)[0], together[i])


@pytest.mark.parametrize("L, K", [(1, 4), (3, 4), (50, 4), (20, 2)])
@pytest.mark.parametrize("bias", [True, False])
def test_fused_conv_silu_matches_float64_reference(L, K, bias):
    g = torch.Generator().manual_seed(L)
    conv = torch.nn.Conv1d(40, 40, K, groups=40, padding=K - 1, bias=bias)
    x = torch.randn(3, L, 80, generator=g).chunk(2, dim=-1)[0]  # a view, as in_proj's output gives it
    y = cpu_fused.conv_silu_cpu(x, conv.weight, conv.bias)
    w, b = conv.weight.double(), None if conv.bias is None else conv.bias.double()
    ref = F.silu(F.conv1d(x.double().transpose(1, 2), w, b, padding=K - 1, groups=40)[..., :L].transpose(1, 2))
    assert y.shape == (3, L, 40) and y.is_contiguous()
    assert_close(y, ref, tol=1e-6)


def test_a_mamba_block_uses_them_only_without_a_backward(monkeypatch):
    torch.manual_seed(0)
    block = Mamba(32).eval()
    u = torch.randn(2, 17, 32)
    calls = []
    for name in ("conv_silu_cpu", "selective_scan_cpu"):
        real = getattr(cpu_fused, name)
        monkeypatch.setattr(
            cpu_fused, name, lambda *a, _real=real, _name=name, **k: calls.append(_name) or _real(*a, **k)
        )
    with torch.inference_mode():
        fused = block(u)
    assert calls == ["conv_silu_cpu", "selective_scan_cpu"]
    trained = block(u)  # parameters require grad: PyTorch's forward
    assert calls == ["conv_silu_cpu", "selective_scan_cpu"] and trained.requires_grad
    monkeypatch.setattr(cpu_fused, "ENABLED", False)
    assert scan_mod.inference_path("cpu") == "torch"
    with torch.inference_mode():
        plain = block(u)
    assert_close(fused, plain, tol=1e-5)
    assert_close(fused, trained.detach(), tol=1e-5)


def test_no_flush_to_zero_for_the_process():
    """-ffast-math is for compiling only: linked in, it would make the whole process flush denormals."""
    assert cpu_fused.available()
    tiny = torch.tensor(1e-30, dtype=torch.float32) * 1e-10  # a float32 denormal; flush-to-zero makes it 0
    assert tiny.item() != 0.0 and (tiny * 1.0).item() == tiny.item()
