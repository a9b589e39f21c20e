"""A process environment with the lerobot plugin installed (its own dist-info on the path), as a user's."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent.parent
PLUGIN = ROOT / "plugins" / "lerobot_policy_smolmamba"


@pytest.fixture(scope="session")
def plugin_env(tmp_path_factory) -> dict:
    """The environment of a process that has the plugin installed (its own dist-info on the path)."""
    tmp = tmp_path_factory.mktemp("plugin")
    src = tmp / "src"
    shutil.copytree(PLUGIN, src, ignore=shutil.ignore_patterns("*.egg-info", "build", "__pycache__"))
    site = tmp / "site"
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "install",
            "-q",
            "--no-deps",
            "--no-build-isolation",
            "--target",
            str(site),
            str(src),
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    (dist,) = site.glob("lerobot_policy_smolmamba-*.dist-info")
    assert "Name: lerobot_policy_smolmamba\n" in (dist / "METADATA").read_text()  # the prefix lerobot looks for
    return {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)])}
