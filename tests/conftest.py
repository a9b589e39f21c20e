"""Shared test set-up: offline and headless; the helpers live in tests/helpers/, one topic a module, loaded
here as plugins (their fixtures, and pytest's assertion rewriting for their asserts)."""

import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", "egl")

pytest_plugins = [
    "helpers.checkpoints",
    "helpers.cli",
    "helpers.datasets",
    "helpers.fake_env",
    "helpers.latex",
    "helpers.plugin",
    "helpers.png",
    "helpers.postgres",
    "helpers.records",
    "helpers.scan_refs",
    "helpers.sim",
    "helpers.training",
]
