"""The Mamba block's inference forwards on the CPU as fused C++ loops (cpu_fused.cpp): the selective
scan, and the causal depthwise conv with its silu.

PyTorch runs each of the scan's 50 steps as five small kernels over the (d_state, d_inner) state; the
C++ loop does a step in one pass, with the softplus before and the D skip and silu gate after, about
twice as fast (benchmarks/bench_chunk_latency.py). The conv loop is about 3.5 times mkldnn's. Neither
has a backward: a forward that needs one (training) runs the PyTorch code.

torch.utils.cpp_extension compiles them on first use into torch's extension cache (TORCH_EXTENSIONS_DIR,
by default ~/.cache/torch_extensions; about 25 s here, then a load in well under a second), which needs
a C++ compiler and ninja (`make setup` installs g++ and ninja-build). Without them, or if the build
fails, the PyTorch code runs instead (logged once). A build killed midway (a Ctrl-C'd or killed sweep, a
test's SIGKILL) leaves torch's lock file behind, on which every later load would wait for good: builds take
an flock of their own first, which the system releases with its process, and clear a lock found under it.
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path

import torch

log = logging.getLogger(__name__)
SOURCE = Path(__file__).with_name("cpu_fused.cpp")
# -ffast-math, only when compiling: linking with it would add crtfastmath.o, which turns on flush-to-zero
# for the whole process. Less its finite-math assumption, under which GCC divides by a reciprocal estimate
# refined by a Newton step: silu's x / (1 + exp(-x)) at x < -88.7 divides by inf and gave NaN, not -0.
# The .cpp declares glibc's vector exp and log1p (libmvec) itself: its headers do so only under full
# -ffast-math.
CFLAGS = ("-O3", "-march=native", "-fopenmp-simd", "-ffast-math", "-fno-finite-math-only")
LDFLAGS = ("-lmvec",)
# False keeps the CPU inference forwards in PyTorch (benchmarks compare the two).
ENABLED = True


def _build_tag() -> str:
    """A short tag of this CPU's instruction sets, the build flags, the source's place and the Python and
    torch it builds for, for the extension's name: the build uses -march=native, so machines that share a
    home directory (and torch's extension cache) with other CPUs each get their own build, a changed flag set
    never loads a build cached under the old one, and two checkouts do not rebuild one directory in turn
    (ninja's build file names the source by its path)."""
    import hashlib
    import platform

    try:
        cpu = next(line for line in Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("flags"))
    except (OSError, StopIteration):
        cpu = platform.processor() or platform.machine()
    where = [str(SOURCE.resolve()), sys.version, torch.__version__]
    return hashlib.sha1("\n".join([cpu, *CFLAGS, *LDFLAGS, *where]).encode()).hexdigest()[:8]


def build_directory(name: str) -> Path:
    """Where the extension `name` is built: torch's extension cache, as torch.utils.cpp_extension names it."""
    return Path(os.environ.get("TORCH_EXTENSIONS_DIR") or Path.home() / ".cache" / "torch_extensions") / name


@contextlib.contextmanager
def building(directory: Path) -> Iterator[None]:
    """Hold `directory`'s build flock for the block; torch's lock file found under it is a killed build's
    (torch's own lock is created and removed within each build, which runs under this flock)."""
    import fcntl

    directory.mkdir(parents=True, exist_ok=True)
    with open(directory / "smva-build.flock", "w") as held:
        fcntl.flock(held, fcntl.LOCK_EX)  # released when the file closes or its process dies
        (directory / "lock").unlink(missing_ok=True)
        yield


@functools.cache
def extension():
    """The built extension module, or None when it cannot be built here (the reason is logged)."""
    from torch.utils import cpp_extension

    if not cpp_extension.is_ninja_available():
        log.warning("fused CPU forwards unavailable: ninja not found; using PyTorch's")
        return None
    try:
        name = f"smva_cpu_fused_{_build_tag()}"
        directory = build_directory(name)
        with building(directory):
            # copies: load appends torch's own flags to the lists it is given
            return cpp_extension.load(
                name,
                [str(SOURCE)],
                extra_cflags=list(CFLAGS),
                extra_ldflags=list(LDFLAGS),
                build_directory=str(directory),
            )
    except (RuntimeError, OSError) as exc:  # no compiler, or it failed: the message says which
        log.warning("fused CPU forwards unavailable (%s); using PyTorch's", str(exc).strip().splitlines()[-1])
        return None


def available() -> bool:
    return extension() is not None


def applies(*tensors: torch.Tensor) -> bool:
    """Whether a forward over these tensors runs fused: on the CPU, not float64 (which stays float64 in
    PyTorch), with no backward to follow, and the extension built."""
    first = tensors[0]
    needs_grad = torch.is_grad_enabled() and any(t.requires_grad for t in tensors)
    return ENABLED and first.device.type == "cpu" and first.dtype != torch.float64 and not needs_grad and available()


def _rows(t: torch.Tensor | None) -> torch.Tensor:
    """float32 with a contiguous last dimension (the kernels' layout); an empty tensor for None."""
    if t is None:
        return torch.empty(0)
    t = t.float()
    return t if t.stride(-1) == 1 else t.contiguous()


def selective_scan_cpu(u, delta, A, B, C, D=None, z=None, delta_bias=None, delta_softplus=False):
    """selective_scan's inference forward (see selective_scan.py for the arguments), float32, on the CPU."""
    y = extension().scan_forward(
        _rows(u),
        _rows(delta),
        A.float().t().contiguous(),
        _rows(B),
        _rows(C),
        _rows(D),
        _rows(z),
        _rows(delta_bias),
        delta_softplus,
    )
    return y.to(u.dtype)


def conv_silu_cpu(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None) -> torch.Tensor:
    """silu(causal depthwise conv1d) of x (batch, L, channels) with a Conv1d's weight (channels, 1, K) and
    bias: the Mamba block's conv over its first K - 1 zero-padded steps, in x's dtype."""
    return extension().conv_silu_forward(_rows(x), weight.float(), _rows(bias)).to(x.dtype)
