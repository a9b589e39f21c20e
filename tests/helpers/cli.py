"""`smva` in a fresh interpreter."""

import subprocess
import sys


def smva(*args: str, cwd=None) -> subprocess.CompletedProcess:
    """`smva ARGS` in a fresh interpreter, through main(), which turns a UserError into one line and exit 2."""
    return subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", *args], cwd=cwd, capture_output=True, text=True, timeout=120
    )
