"""A collated dataset batch turned into a policy's inputs (training and the offline probe alike)."""

from __future__ import annotations

import torch

# lerobot's prefix of every camera key: LIBERO's two, or whatever cameras another robot's dataset has.
CAMERA_PREFIX = "observation.images."


def to_policy_batch(batch: dict, preprocessor) -> dict:
    """Cameras uint8 -> [0, 1] floats (the dataset hands out uint8: 4x cheaper across worker pipes),
    then lerobot's preprocessor (normalize state/action, tokenize the task, move to the device)."""
    for key in [k for k in batch if k.startswith(CAMERA_PREFIX)]:
        if batch[key].dtype == torch.uint8:
            batch[key] = batch[key].to(torch.float32) / 255.0
    return preprocessor(batch)
