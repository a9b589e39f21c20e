"""The Triton selective scan, run on the CPU by Triton's interpreter, against the float64 reference.

triton.jit reads TRITON_INTERPRET when it decorates a kernel, triton's own library functions
included (at `import triton`), so the variable must be set before triton is first imported. The
interpreted tests therefore run in a fresh interpreter: `test_under_triton_interpreter` reruns this
module in a subprocess with TRITON_INTERPRET=1 (leaving this process's triton, which CUDA tests may
compile with, alone); in this process they are skipped.
"""

import os
import subprocess
import sys

import pytest
import torch
from helpers.scan_refs import assert_close, ref_scan, scan_grads, scan_inputs

import smolmamba_cli

pytest.importorskip("triton")
pytestmark = pytest.mark.filterwarnings("ignore:Conversion of an array with ndim:DeprecationWarning")  # interpreter
INTERPRETING = os.environ.get("TRITON_INTERPRET") == "1"
interpreted = pytest.mark.skipif(not INTERPRETING, reason="runs in test_under_triton_interpreter's subprocess")
if INTERPRETING:
    from smolmamba_cli.policies.smolmamba import triton_scan as ts


@pytest.mark.skipif(INTERPRETING, reason="this is the subprocess")
def test_under_triton_interpreter():
    env = {**os.environ, "TRITON_INTERPRET": "1"}
    root = os.path.dirname(os.path.dirname(os.path.abspath(smolmamba_cli.__file__)))  # this checkout, not another
    env["PYTHONPATH"] = os.pathsep.join([root, os.path.dirname(__file__), env.get("PYTHONPATH", "")])
    run = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", __file__],
        check=False,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout[-6000:] + run.stderr[-3000:]
    assert " passed" in run.stdout and "skipped" in run.stdout  # the interpreted tests ran, this one not


@interpreted
def test_kernels_are_interpreted():
    from triton.runtime.interpreter import InterpretedFunction

    assert isinstance(ts._scan_fwd, InterpretedFunction) and isinstance(ts._scan_bwd, InterpretedFunction)


@pytest.fixture(autouse=True)
def small_tiles(monkeypatch):
    """Tiles small enough to be quick in the interpreter, and several chunks and channel blocks per
    scan, so that the carries between chunks and the partial sums across programs are exercised."""
    if INTERPRETING:
        monkeypatch.setattr(ts, "T_CHUNK", 4)
        monkeypatch.setattr(ts, "BLOCK_D", 8)


CASES = {  # name: (batch, L, d_inner, d_state, optional arguments given, softplus)
    "all": (2, 7, 6, 3, ("D", "z", "delta_bias"), True),
    "bare": (1, 6, 8, 4, (), False),
    "one-step": (2, 1, 5, 3, ("D", "delta_bias"), True),
    "z-only": (1, 9, 5, 2, ("z",), False),
}


@interpreted
@pytest.mark.parametrize("case", list(CASES))
def test_triton_scan_matches_float64_reference(case):
    b, L, d, n, given, softplus = CASES[case]
    inputs = {k: v for k, v in scan_inputs(b, L, d, n).items() if k in ("u", "delta", "A", "B", "C", *given)}
    if not softplus:  # positive, small step sizes without the softplus
        inputs["delta"] = 0.05 + 0.1 * inputs["delta"].abs()
    grad_out = torch.randn(b, L, d)
    y, grads = scan_grads(lambda **kw: ts.selective_scan_triton(**kw, delta_softplus=softplus), inputs, grad_out)
    y_ref, grads_ref = scan_grads(
        lambda **kw: ref_scan(**kw, delta_softplus=softplus), {k: v.double() for k, v in inputs.items()}, grad_out
    )
    assert y.dtype == torch.float32
    assert_close(y, y_ref)
    assert set(grads) == set(inputs)
    for name in inputs:
        assert_close(grads[name], grads_ref[name])


@interpreted
def test_triton_scan_bf16_inputs():
    inputs = scan_inputs(1, 9, 8, 4)
    for k in ("u", "delta", "B", "C", "z"):
        inputs[k] = inputs[k].bfloat16()
    grad_out = torch.randn(1, 9, 8)
    y, grads = scan_grads(lambda **kw: ts.selective_scan_triton(**kw, delta_softplus=True), inputs, grad_out)
    y_ref, grads_ref = scan_grads(
        lambda **kw: ref_scan(**kw, delta_softplus=True),
        {k: v.double() for k, v in inputs.items()},
        grad_out.bfloat16(),
    )
    assert y.dtype == torch.bfloat16
    assert_close(y, y_ref, tol=1e-2)
    for name, grad in grads.items():
        assert grad.dtype == inputs[name].dtype
        assert_close(grad, grads_ref[name], tol=2e-2)


@interpreted
def test_no_grad_forward_skips_the_states_and_matches():
    inputs = scan_inputs(1, 10, 8, 4)
    with torch.no_grad():
        y = ts.selective_scan_triton(**inputs, delta_softplus=True)
    y_grad = ts.selective_scan_triton(**{k: v.requires_grad_() for k, v in inputs.items()}, delta_softplus=True)
    torch.testing.assert_close(y, y_grad.detach(), rtol=0, atol=0)
    assert_close(y, ref_scan(**{k: v.detach().double() for k, v in inputs.items()}, delta_softplus=True))
