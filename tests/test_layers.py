"""The stages import only downwards: the import-linter layers contract in pyproject.toml holds, and it
counts an import inside a function (most of the package's imports of heavy stages are lazy)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")


def lint_imports(package_parent: Path) -> subprocess.CompletedProcess:
    """lint-imports on the smolmamba_cli found first under `package_parent`, with the project's contract."""
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo", "--config", str(ROOT / "pyproject.toml")],
        cwd=package_parent,
        env={**os.environ, "PYTHONPATH": str(package_parent)},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_package_keeps_its_layers():
    r = lint_imports(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 kept, 0 broken" in r.stdout


def test_a_lazy_import_of_a_higher_stage_breaks_the_contract(tmp_path):
    shutil.copytree(ROOT / "smolmamba_cli", tmp_path / "smolmamba_cli", ignore=shutil.ignore_patterns("__pycache__"))
    suites = tmp_path / "smolmamba_cli" / "libero" / "suites.py"
    # The bottom stage reaching up to the sweep, inside a function as the package's heavy imports are.
    upwards = "\n\ndef _upwards():\n    from ..evaluation import sweep\n\n    return sweep\n"
    suites.write_text(suites.read_text() + upwards)
    r = lint_imports(tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert "smolmamba_cli.libero.suites -> smolmamba_cli.evaluation.sweep" in r.stdout
    assert "0 kept, 1 broken" in r.stdout
