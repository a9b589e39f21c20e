"""Processors of SmolMamba: SmolVLA's (normalize, tokenize, device moves); the temporal mixer changes none of them.

lerobot finds `make_<type>_pre_post_processors` in the policy's processor_* module by name (lerobot-train).
"""

from __future__ import annotations

from lerobot.policies.smolvla.processor_smolvla import make_smolvla_pre_post_processors


def make_smolmamba_pre_post_processors(config, dataset_stats: dict | None = None):
    """(preprocessor, postprocessor) for a SmolMambaConfig, with normalization from `dataset_stats`."""
    return make_smolvla_pre_post_processors(config, dataset_stats)
