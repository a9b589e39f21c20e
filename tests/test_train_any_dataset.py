"""`smva train` on a dataset that is not LIBERO's: an SO-101-shaped one (6 joints, 2 cameras at 48x80). The
policy's features are the dataset's, B0 and M1 train, and their parameter counts and mixer swap are LIBERO's."""

import pytest
from helpers.datasets import SO101_CAMERAS, SO101_JOINTS
from helpers.training import tiny_train_options

from smolmamba_cli import experts
from smolmamba_cli.data.datasets import config_features, key_map
from smolmamba_cli.data.tiny_dataset import features as libero_features
from smolmamba_cli.errors import UserError
from smolmamba_cli.training.train import train

pytestmark = pytest.mark.slow


def test_libero_datasets_keep_the_default_features():
    assert config_features(libero_features("lerobot"), "x") == {}
    assert config_features(libero_features("physical-intelligence"), "x") == {}


def test_the_dataset_s_own_features(so101_root):
    from lerobot.datasets import LeRobotDatasetMetadata

    feats = LeRobotDatasetMetadata("local/so101", root=so101_root).features
    assert key_map(feats, "x") == {k: k for k in config_features(feats, "x")["input_features"]} | {"action": "action"}
    got = config_features(feats, "x")
    cams = {f"observation.images.{n}": (3, *size) for n, size in SO101_CAMERAS.items()}
    assert {k: tuple(f.shape) for k, f in got["input_features"].items()} == {
        **cams,
        "observation.state": (len(SO101_JOINTS),),
    }
    assert tuple(got["output_features"]["action"].shape) == (len(SO101_JOINTS),)
    no_camera = {k: v for k, v in feats.items() if not k.startswith("observation.images.")}
    with pytest.raises(UserError, match="has no camera feature"):
        key_map(no_camera, "x")
    flat_state = {**feats, "observation.state": {**feats["observation.state"], "shape": (2, 3)}}
    with pytest.raises(UserError, match="no 'observation.state' feature of one dimension"):
        key_map(flat_state, "x")


@pytest.mark.parametrize("mixer", ["attention", "mamba"])
def test_b0_and_m1_train_on_so101(tmp_path, so101_root, mixer):
    result = train(tiny_train_options(tmp_path, so101_root, mixer=mixer, steps=4, batch_size=4))
    assert result.status == "done" and result.final_loss == result.final_loss  # a finite, recorded loss
    policy, _, post, _ = experts.load_pretrained(result.checkpoint, "cpu")
    assert set(policy.config.image_features) == {f"observation.images.{n}" for n in SO101_CAMERAS}
    assert policy.config.robot_state_feature.shape == (6,) and policy.config.action_feature.shape == (6,)
    # SmolVLA pads state and action to 32 values, so the counts (and M1's -23.6% of the paper's
    # architecture) do not depend on the robot: the same as LIBERO's at the same preset.
    libero = experts.param_counts(experts.make_policy(experts.make_config(mixer, "tiny"), "meta"))
    assert experts.param_counts(policy)["trainable"] == libero["trainable"]
    assert ("mamba" in experts.param_counts(policy)["components"]) == (mixer == "mamba")
