"""The common-random-numbers scheme spelled out: each key is the sha256 of its parts joined by '/', read little
endian (32 bits for a scene seed, 128 for a noise key), and the noise is Philox's float32 standard normal
of that key. A stored rollout was drawn under these exact bits (protocol noise_scheme crn-v2), so any change
to them must come with a new scheme name; test_crn checks the properties (distinct keys, batch invariance)."""

import hashlib

import numpy as np
import torch

from smolmamba_cli.evaluation.noise import NOISE_SCHEME, chunk_noise, draw, noise_key, scene_seed


def _sha(text: str) -> bytes:
    return hashlib.sha256(text.encode()).digest()


def test_the_scheme_is_crn_v2():
    assert NOISE_SCHEME == "crn-v2"


def test_a_scene_seed_is_the_first_4_bytes_of_its_sha256():
    expected = int.from_bytes(_sha("crn-v2/scene/7/libero_goal/3/9")[:4], "little")
    assert scene_seed(7, "libero_goal", 3, 9) == expected


def test_a_noise_key_is_the_first_16_bytes_of_its_sha256():
    expected = int.from_bytes(_sha("crn-v2/noise/7/libero_10/3/9/25/4")[:16], "little")
    assert noise_key(7, "libero_10", 3, 9, 25, 4) == expected
    assert expected >= 2**64  # all 128 bits, not a 64-bit seed


def test_the_noise_is_philox_standard_normal_float32_of_the_key():
    key = noise_key(0, "libero_goal", 0, 3, 25, 2)
    expected = np.random.Generator(np.random.Philox(key=key)).standard_normal((4, 6), np.float32)
    got = draw(key, (4, 6))
    assert got.dtype == torch.float32 and got.device.type == "cpu"
    assert np.array_equal(got.numpy(), expected)
    assert torch.equal(chunk_noise(0, "libero_goal", 0, 3, 25, 2, (4, 6)), got)
