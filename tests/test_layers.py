"""The stages import only downwards and no modules import each other round a circle: the import-linter
contracts in pyproject.toml hold, and they count an import inside a function (most of the package's
imports of heavy stages are lazy)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
LAZY = "\n\ndef _lazy():\n    from {module} import {name}\n\n    return {name}\n"


def lint_imports(package_parent: Path) -> subprocess.CompletedProcess:
    """lint-imports on the smolmamba_cli found first under `package_parent`, with the project's contracts."""
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache", "--no-logo", "--config", str(ROOT / "pyproject.toml")],
        cwd=package_parent,
        env={**os.environ, "PYTHONPATH": str(package_parent)},
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_the_package_keeps_its_contracts():
    r = lint_imports(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "2 kept, 0 broken" in r.stdout


# (where the import goes, what it imports, the broken chain lint-imports names, kept and broken counts)
CASES = [
    # The bottom stage reaching up to the sweep (and so round a circle: the sweep reads the catalog).
    ("libero/suites.py", ("..evaluation", "sweep"), "libero.suites -> smolmamba_cli.evaluation.sweep", "0 kept, 2"),
    # A renderer importing the page that imports it: no layer is crossed.
    ("report/html.py", (".", "page"), ".page -> .html", "1 kept, 1"),
]


@pytest.mark.parametrize("module, imported, broken, summary", CASES)
def test_a_lazy_import_breaks_a_contract(tmp_path, module, imported, broken, summary):
    shutil.copytree(ROOT / "smolmamba_cli", tmp_path / "smolmamba_cli", ignore=shutil.ignore_patterns("__pycache__"))
    path = tmp_path / "smolmamba_cli" / module
    path.write_text(path.read_text() + LAZY.format(module=imported[0], name=imported[1]))
    r = lint_imports(tmp_path)
    assert r.returncode == 1, r.stdout + r.stderr
    assert broken in r.stdout
    assert f"{summary} broken" in r.stdout
