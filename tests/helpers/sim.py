"""The real simulator for the tests that need one: a LIBERO env built once per test module."""

import pytest


@pytest.fixture(scope="module")
def libero_object_env():
    """libero_object task 0 at 64x64 cameras: small renders, the simulator itself."""
    from smolmamba_cli.libero import env as libero_env

    task = libero_env.suite_tasks("libero_object", [0])[0]
    e = libero_env.make_env(task, (64, 64))
    yield e
    e.close()
