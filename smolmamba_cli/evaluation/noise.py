"""Common random numbers: the randomness of a rollout depends only on where it is in the grid.

The flow-matching noise of every policy call comes from its own generator, seeded by (noise seed, suite,
task, init state, horizon, replanning step), and the scene of every reset by (noise seed, suite, task,
init state). Nothing of the model, the batch, the worker or the shard goes in, so B0 and M1 see the
same noise at the same point, and a rollout is the same alone, in a batch, after a resume or in a shard.
Noise is drawn on the CPU in float32 (the sampler's own dtype) and then moved, so devices agree.
"""

from __future__ import annotations

import hashlib

NOISE_SCHEME = "crn-v1"  # the key and generator below; a change to either needs a new name


def _key_seed(*parts) -> int:
    """A 64-bit seed from the key parts (sha256: stable across processes, unlike hash())."""
    return int.from_bytes(hashlib.sha256("/".join(map(str, parts)).encode()).digest()[:8], "little")


def scene_seed(noise_seed: int, suite: str, task_id: int, init_state: int) -> int:
    """The seed of a reset (LIBERO places its fixtures from NumPy's global generator, which lerobot's
    LiberoEnv.reset(seed) seeds): 32 bits, as np.random.seed takes."""
    return _key_seed(NOISE_SCHEME, "scene", noise_seed, suite, task_id, init_state) % 2**32


def chunk_noise(
    noise_seed: int, suite: str, task_id: int, init_state: int, horizon: int, step: int, shape: tuple[int, ...]
):
    """The sampler noise of one episode's policy call number `step` (0-based), a float32 CPU tensor."""
    import torch

    generator = torch.Generator().manual_seed(
        _key_seed(NOISE_SCHEME, "noise", noise_seed, suite, task_id, init_state, horizon, step)
    )
    return torch.randn(shape, generator=generator, dtype=torch.float32)


__all__ = ["NOISE_SCHEME", "chunk_noise", "scene_seed"]
