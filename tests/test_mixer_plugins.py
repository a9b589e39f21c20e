"""Mixers from other packages (entry point group smva.mixers): the example package under examples/ trains
at the tiny preset, counts its parameters and is causal, with no change to smva; an entry point that does
not import and one that breaks the shape contract are each named in one line and stop nothing else.

The packages are registered as pip would, without pip: a *.dist-info folder with entry_points.txt on the
PYTHONPATH of a fresh interpreter (importlib.metadata reads the same files), the example's entry points
copied from its own pyproject.toml."""

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow  # fresh interpreters that import torch and lerobot: 10-60 s each

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "smva-mixer-example"
# A layer whose block drops the last position: (batch, L, d) -> (batch, L - 1, d).
BAD_SHAPE = """
from smolmamba_cli.policies.smolmamba.mixers import MixerLayer, MixerSpec

class Truncating(MixerLayer):
    name = "bad-shape"

    def __init__(self, d_model, eps=1e-5, device=None, dtype=None):
        super().__init__()

    def forward(self, x):
        return x[:, :-1]

SPEC = MixerSpec("bad-shape", "BAD", "drops a position", Truncating)
"""


def _dist_info(site: Path, name: str, entry_points: dict[str, str]) -> None:
    info = site / f"{name.replace('-', '_')}-0.1.0.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {name}\nVersion: 0.1.0\n")
    lines = "".join(f"{k} = {v}\n" for k, v in entry_points.items())
    (info / "entry_points.txt").write_text(f"[smva.mixers]\n{lines}")


@pytest.fixture(scope="module")
def plugin_env(tmp_path_factory):
    """Environment of a fresh interpreter in which the example and two broken packages are installed."""
    site = tmp_path_factory.mktemp("site")
    project = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())["project"]
    _dist_info(site, project["name"], project["entry-points"]["smva.mixers"])
    (site / "smva_bad_shape.py").write_text(BAD_SHAPE)
    _dist_info(site, "smva-broken", {"missing": "smva_no_such_module:SPEC", "bad-shape": "smva_bad_shape:SPEC"})
    path = os.pathsep.join([str(site), str(EXAMPLE / "src"), os.environ.get("PYTHONPATH", "")])
    return {**os.environ, "PYTHONPATH": path}


def _smva(env, *args, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", *args], capture_output=True, text=True, env=env, timeout=timeout
    )


def _train(env, tmp_path, tiny_root, mixer):
    args = ["train", "--mixer", mixer, "--seed", "0", "--preset", "tiny", "--steps", "3", "--batch-size", "4"]
    args += ["--dataset", str(tiny_root), "--output", str(tmp_path / "out"), "--db", str(tmp_path / "r.db")]
    return _smva(env, *args)


def test_the_example_mixer_trains_and_broken_ones_are_named_once(plugin_env, tmp_path, tiny_root):
    done = _train(plugin_env, tmp_path, tiny_root, "ema")
    assert done.returncode == 0, done.stderr
    assert done.stdout.startswith("run 1: 3 steps, final loss ")
    warnings = [line for line in done.stderr.splitlines() if line.startswith("warning: mixer")]
    assert len(warnings) == 2, done.stderr
    bad, missing = sorted(warnings)  # 'bad-shape' < 'missing'
    assert "'missing' left out: entry point smva_no_such_module:SPEC: ModuleNotFoundError" in missing
    contract = "breaks the shape contract: (batch, L, d_model) (2, 7, 64) -> (2, 6, 64)"
    assert f"'bad-shape' left out: entry point smva_bad_shape:SPEC: ValueError: {contract}" in bad
    listed = _smva(plugin_env, "runs", "--json", "--db", str(tmp_path / "r.db"))
    assert '"label": "EMA"' in listed.stdout and '"mixer": "ema"' in listed.stdout


@pytest.mark.parametrize(
    ("mixer", "reason"),
    [("bad-shape", "breaks the shape contract"), ("missing", "No module named 'smva_no_such_module'")],
)
def test_asking_for_a_broken_mixer_is_one_line(plugin_env, tmp_path, tiny_root, mixer, reason):
    failed = _train(plugin_env, tmp_path, tiny_root, mixer)
    assert failed.returncode == 2 and not (tmp_path / "out").exists()
    # The other broken mixer is a warning; the asked-for one is the error, in one line.
    (line,) = [line for line in failed.stderr.splitlines() if repr(mixer) in line]
    assert f"mixer {mixer!r} did not load: " in line and reason in line and not line.startswith("warning")


def test_params_and_the_causality_check_take_the_example(plugin_env):
    counts = _smva(plugin_env, "params", "--preset", "tiny", "--no-flops", "--json")
    assert counts.returncode == 0, counts.stderr
    assert '"EMA"' in counts.stdout and '"B0"' in counts.stdout
    # The registry's own causality test, run unchanged over the mixers it finds: the example's among them.
    test = "tests/test_mixers.py::test_causal_over_action_positions[ema]"
    checked = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-n", "0", "-p", "no:cacheprovider", test],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=plugin_env,
        timeout=600,
    )
    assert checked.returncode == 0 and "1 passed" in checked.stdout, checked.stdout[-3000:]


def test_a_plugin_that_clashes_with_a_built_in_never_replaces_or_breaks_it(tmp_path):
    """An entry point named like a built-in mixer is refused and noted, and the built-in still resolves."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "smva_clash.py").write_text(BAD_SHAPE.replace('MixerSpec("bad-shape", "BAD"', 'MixerSpec("mamba", "M9"'))
    _dist_info(site, "smva-clash", {"mamba": "smva_clash:SPEC"})
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")])}
    probe = "from smolmamba_cli.policies.smolmamba.mixers import BROKEN, get\n"
    probe += "print(BROKEN['mamba'], get('mamba').label)"
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "registered already" in done.stdout and done.stdout.rstrip().endswith(" M1")
