"""A collated dataset batch turned into a policy's inputs (training and the offline probe alike)."""

from __future__ import annotations

import torch

from .datasets import IMAGE, IMAGE2

CAMERAS = (IMAGE, IMAGE2)


def to_policy_batch(batch: dict, preprocessor) -> dict:
    """Cameras uint8 -> [0, 1] floats (the dataset hands out uint8: 4x cheaper across worker pipes),
    then lerobot's preprocessor (normalize state/action, tokenize the task, move to the device)."""
    for key in CAMERAS:
        if batch[key].dtype == torch.uint8:
            batch[key] = batch[key].to(torch.float32) / 255.0
    return preprocessor(batch)
