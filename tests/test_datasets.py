"""LIBERO datasets: sources, feature mapping of the three hub forms, refusals, action windows."""

import numpy as np
import pytest
import torch
from helpers.datasets import write_stateless_dataset

from smolmamba_cli.data.datasets import (
    ACTION,
    IMAGE,
    IMAGE2,
    STATE,
    check_dataset,
    delta_timestamps,
    key_map,
    open_training_data,
    resolve_source,
)
from smolmamba_cli.data.tiny_dataset import EPISODES, FPS, FRAMES_PER_EPISODE, build_tiny_dataset, features
from smolmamba_cli.errors import UserError


def test_sources(tmp_path):
    local = resolve_source(str(tmp_path), "r1")
    assert local.root == tmp_path.resolve() and local.revision == "r1" and local.name == str(tmp_path.resolve())
    hub = resolve_source("lerobot/libero", "v3.0")
    assert (hub.root, hub.repo_id, hub.revision) == (None, "lerobot/libero", "v3.0")
    for missing in (str(tmp_path / "nope"), "./lerobot/libero", "a/b/c"):
        with pytest.raises(UserError, match="does not exist"):
            resolve_source(missing)


def test_hub_dataset_offline_is_a_user_error(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_LEROBOT_HOME", str(tmp_path))
    with pytest.raises(UserError, match="cannot open dataset lerobot/libero"):
        check_dataset(resolve_source("lerobot/libero", "v3.0"))


def test_directory_that_is_not_a_dataset(tmp_path):
    with pytest.raises(UserError, match="not a LeRobot dataset"):
        check_dataset(resolve_source(str(tmp_path)))


def test_key_maps_of_the_hub_forms():
    lerobot_form = features("lerobot")
    assert key_map(lerobot_form, "x") == {k: k for k in (IMAGE, IMAGE2, STATE, ACTION)}
    pi_form = features("physical-intelligence")
    assert key_map(pi_form, "x") == {"image": IMAGE, "wrist_image": IMAGE2, "state": STATE, "actions": ACTION}
    no_state = {k: v for k, v in lerobot_form.items() if k != STATE}
    with pytest.raises(UserError, match=r"no 'observation.state' feature \(nor 'state'\)"):
        key_map(no_state, "x")
    wide_action = {**lerobot_form, ACTION: {"dtype": "float32", "shape": (14,), "names": None}}
    with pytest.raises(UserError, match=r"'action' has shape \(14,\), the policy needs \(7,\)"):
        key_map(wide_action, "x")


def test_delta_timestamps_cover_the_chunk(tiny_config):
    dt = delta_timestamps({"actions": ACTION, "state": STATE}, tiny_config, fps=10)
    assert dt["actions"] == [i / 10 for i in range(50)]
    assert dt["state"] == [0.0]


def test_tiny_dataset_is_libero_shaped(tiny_root, tiny_config):
    data = open_training_data(resolve_source(str(tiny_root)), tiny_config)
    assert data.num_frames == len(EPISODES) * FRAMES_PER_EPISODE
    assert data.dataset.dataset.meta.fps == FPS
    item = data.dataset[FRAMES_PER_EPISODE - 3]  # near an episode's end: the window is padded
    assert item[IMAGE].shape == (3, 64, 64) and item[IMAGE].dtype == torch.uint8
    assert item[STATE].shape == (1, 8) and item[ACTION].shape == (50, 7)
    assert item["action_is_pad"].sum() == 50 - 3
    assert isinstance(item["task"], str) and item["task"]
    assert set(data.stats) == {IMAGE, IMAGE2, STATE, ACTION}
    assert data.revision is None and data.episode_from == [i * FRAMES_PER_EPISODE for i in range(len(EPISODES))]


def test_physical_intelligence_keys_map_onto_the_policy(tiny_root, tiny_config, tmp_path):
    pi_root = build_tiny_dataset(tmp_path / "pi", layout="physical-intelligence")
    meta, mapping = check_dataset(resolve_source(str(pi_root)))
    assert {"image", "wrist_image", "state", "actions"} <= set(meta.features) and STATE not in meta.features
    ours = open_training_data(resolve_source(str(tiny_root)), tiny_config)
    pi = open_training_data(resolve_source(str(pi_root)), tiny_config)
    a, b = ours.dataset[40], pi.dataset[40]
    assert set(a) == set(b)
    for key in (STATE, ACTION, "action_is_pad"):
        assert torch.equal(a[key], b[key]), key
    assert a["task"] == b["task"]
    # Cameras were re-encoded (lossy video) but are the same pictures.
    assert np.abs(a[IMAGE].float() - b[IMAGE].float()).mean() < 8
    np.testing.assert_allclose(pi.stats[ACTION]["mean"], ours.stats[ACTION]["mean"], rtol=1e-5)


def test_dataset_without_state_is_refused(tmp_path):
    write_stateless_dataset(tmp_path / "nostate")
    with pytest.raises(UserError, match="has no 'observation.state' feature"):
        check_dataset(resolve_source(str(tmp_path / "nostate")))


def test_processes_sharing_the_cache_record_the_tiny_dataset_once(tmp_path, monkeypatch):
    """Two builders of one cache (xdist workers, two commands on a fresh machine): the second waits for the
    first and finds its dataset, instead of recording a copy it then fails to move into place."""
    import threading
    import time

    from smolmamba_cli.data import tiny_dataset

    writes = []

    def slow_write(root, episodes, layout):
        writes.append(root)
        time.sleep(0.5)  # long enough for the other builder to arrive while this one records
        (root / "meta").mkdir(parents=True)
        (root / "meta" / "info.json").write_text("{}")
        return root

    monkeypatch.setattr(tiny_dataset, "write_dataset", slow_write)
    monkeypatch.setattr(tiny_dataset, "record_episodes", lambda: iter(()))
    root = tmp_path / "tiny"
    got = []
    builders = [threading.Thread(target=lambda: got.append(tiny_dataset.build_tiny_dataset(root))) for _ in range(2)]
    for b in builders:
        b.start()
    for b in builders:
        b.join()
    assert got == [root, root]
    assert writes == [root]
