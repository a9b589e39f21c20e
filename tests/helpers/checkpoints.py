"""Tiny B0/M1 models: a saved checkpoint and the tiny config."""

from pathlib import Path

import pytest


def build_tiny_checkpoint(path: Path, mixer: str = "mamba", seed: int = 0) -> Path:
    """A random tiny B0/M1 saved the way `smva train` saves, with made-up normalization stats."""
    import torch

    from smolmamba_cli import experts

    torch.manual_seed(seed)
    config = experts.make_config(mixer, preset="tiny")
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return experts.save_pretrained(path, experts.make_policy(config), pre, post, {"seed": seed})


@pytest.fixture(scope="session")
def tiny_config():
    from smolmamba_cli import experts

    return experts.make_config("attention", "tiny", device="cpu")


@pytest.fixture(scope="session")
def tiny_b0_m1(tmp_path_factory) -> list[Path]:
    """A tiny B0 and a tiny M1 checkpoint (seed 1), built once per test process for the sweeps that run them."""
    root = tmp_path_factory.mktemp("ckpts")
    return [build_tiny_checkpoint(root / "b0", "attention", seed=1), build_tiny_checkpoint(root / "m1", "mamba", 1)]
