"""Tiny B0/M1 shaped for Meta-World: lerobot's one camera `observation.image`, 4 state and 4 action values."""

from pathlib import Path

import pytest


def build_metaworld_checkpoint(path: Path, mixer: str, seed: int = 0) -> Path:
    """A random tiny policy with Meta-World's features, saved the way `smva train` saves, made-up stats."""
    import torch
    from lerobot.configs import FeatureType, PolicyFeature

    from smolmamba_cli import experts

    torch.manual_seed(seed)
    config = experts.make_config(
        mixer,
        preset="tiny",
        input_features={
            "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 480, 480)),
            "observation.state": PolicyFeature(FeatureType.STATE, (4,)),
        },
        output_features={"action": PolicyFeature(FeatureType.ACTION, (4,))},
    )
    stats = {
        "observation.state": {"mean": torch.zeros(4), "std": torch.ones(4)},
        "action": {"mean": torch.zeros(4), "std": torch.full((4,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return experts.save_pretrained(path, experts.make_policy(config), pre, post, {"seed": seed})


@pytest.fixture(scope="session")
def metaworld_b0_m1(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("mw-ckpts")
    pairs = (("b0", "attention"), ("m1", "mamba"))
    return [build_metaworld_checkpoint(root / label, mixer, 1) for label, mixer in pairs]
