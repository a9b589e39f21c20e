"""Common random numbers: the randomness of a rollout depends only on where it is in the grid.

The flow-matching noise of every policy call comes from its own generator, keyed by (noise seed, suite,
task, init state, horizon, replanning step), and the scene of every reset by (noise seed, suite, task,
init state). Nothing of the model, the batch, the worker or the shard goes in, so B0 and M1 see the
same noise at the same point, and a rollout is the same alone, in a batch, after a resume or in a shard.
Noise is drawn on the CPU in float32 (the sampler's own dtype) and then moved, so devices agree.

The noise generator is NumPy's Philox-4x64, a counter-based generator keyed by 128 bits of the key's
sha256: torch's CPU generator (mt19937) keeps only the low 32 bits of a seed, so keys of the paper's
grid shared noise (crn-v1).
"""

from __future__ import annotations

import hashlib

NOISE_SCHEME = "crn-v2"  # the key and generator below; a change to either needs a new name


def _digest(*parts) -> bytes:
    """sha256 of the key parts: stable across processes, unlike hash()."""
    return hashlib.sha256("/".join(map(str, parts)).encode()).digest()


def scene_seed(noise_seed: int, suite: str, task_id: int, init_state: int) -> int:
    """The seed of a reset (LIBERO places its fixtures from NumPy's global generator, which lerobot's
    LiberoEnv.reset(seed) seeds): 32 bits, as np.random.seed takes."""
    return int.from_bytes(_digest(NOISE_SCHEME, "scene", noise_seed, suite, task_id, init_state)[:4], "little")


def noise_key(noise_seed: int, suite: str, task_id: int, init_state: int, horizon: int, step: int) -> int:
    """The 128-bit Philox key of one policy call's noise."""
    digest = _digest(NOISE_SCHEME, "noise", noise_seed, suite, task_id, init_state, horizon, step)
    return int.from_bytes(digest[:16], "little")


def draw(key: int, shape: tuple[int, ...]):
    """Standard normal float32 noise of a 128-bit key, as a CPU tensor."""
    import numpy as np
    import torch

    return torch.from_numpy(np.random.Generator(np.random.Philox(key=key)).standard_normal(shape, np.float32))


def chunk_noise(
    noise_seed: int, suite: str, task_id: int, init_state: int, horizon: int, step: int, shape: tuple[int, ...]
):
    """The sampler noise of one episode's policy call number `step` (0-based), a float32 CPU tensor."""
    return draw(noise_key(noise_seed, suite, task_id, init_state, horizon, step), shape)


__all__ = ["NOISE_SCHEME", "chunk_noise", "draw", "noise_key", "scene_seed"]
