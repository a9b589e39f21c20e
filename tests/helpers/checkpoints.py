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


def build_tiny_robot_checkpoint(path: Path, mixer: str = "mamba", seed: int = 0) -> Path:
    """A random tiny B0/M1 for the `smva_mock` robot's default shape (an SO-101: 6 joints, cameras front
    and wrist at 48x80), its features read from the robot by lerobot's helpers as lerobot-record would."""
    import torch
    from lerobot.utils.feature_utils import dataset_to_policy_features, hw_to_dataset_features

    from smolmamba_cli import experts
    from smolmamba_cli.robot.config_smva_mock import SmvaMockConfig
    from smolmamba_cli.robot.smva_mock import SmvaMock

    robot = SmvaMock(SmvaMockConfig(calibration_dir=path.parent / "calibration"))
    feats = dataset_to_policy_features(
        {
            **hw_to_dataset_features(robot.observation_features, "observation"),
            **hw_to_dataset_features(robot.action_features, "action"),
        }
    )
    torch.manual_seed(seed)
    config = experts.make_config(
        mixer,
        preset="tiny",
        input_features={k: f for k, f in feats.items() if k != "action"},
        output_features={"action": feats["action"]},
    )
    stats = {
        "observation.state": {"mean": torch.zeros(6), "std": torch.full((6,), 10.0)},
        "action": {"mean": torch.zeros(6), "std": torch.full((6,), 10.0)},
    }
    pre, post = experts.make_processors(config, stats)
    return experts.save_pretrained(path, experts.make_policy(config), pre, post, {"seed": seed})
