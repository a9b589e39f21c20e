"""Processors of PiMamba: lerobot's pi0 / pi0.5 ones (the axes change none of them).

lerobot's makers load PaliGemma's tokenizer (gated on the hub) when they build the pipeline. Given a local
`tokenizer_name` (the tiny size's), the same steps of lerobot's are composed in lerobot's order with that
tokenizer instead (tests/test_pimamba.py checks the order against lerobot's makers).
"""

from __future__ import annotations

from lerobot.policies.pi0.processor_pi0 import Pi0NewLineProcessor, make_pi0_pre_post_processors
from lerobot.policies.pi05.processor_pi05 import (
    Pi05PrepareStateTokenizerProcessorStep,
    make_pi05_pre_post_processors,
)
from lerobot.processor import (
    AbsoluteActionsProcessorStep,
    RelativeActionsProcessorStep,
    TokenizerProcessorStep,
    make_default_policy_processor_steps,
    make_policy_processor_pipelines,
)


def make_pi0mamba_pre_post_processors(config, dataset_stats: dict | None = None, tokenizer_name: str | None = None):
    if tokenizer_name is None:
        return make_pi0_pre_post_processors(config, dataset_stats)
    steps, relative = make_default_policy_processor_steps(config, dataset_stats), _relative(config)
    return make_policy_processor_pipelines(
        input_steps=[
            steps.rename_observations,
            steps.add_batch_dim,
            Pi0NewLineProcessor(),
            _tokenizer(config, tokenizer_name),
            steps.to_device,
            relative,
            steps.normalize,
        ],
        output_steps=_output_steps(steps, config, relative),
    )


def make_pi05mamba_pre_post_processors(config, dataset_stats: dict | None = None, tokenizer_name: str | None = None):
    if tokenizer_name is None:
        return make_pi05_pre_post_processors(config, dataset_stats)
    steps, relative = make_default_policy_processor_steps(config, dataset_stats), _relative(config)
    return make_policy_processor_pipelines(
        input_steps=[
            steps.rename_observations,
            steps.add_batch_dim,
            relative,
            steps.normalize,
            Pi05PrepareStateTokenizerProcessorStep(max_state_dim=config.max_state_dim),
            _tokenizer(config, tokenizer_name),
            steps.to_device,
        ],
        output_steps=_output_steps(steps, config, relative),
    )


def _relative(config):
    return RelativeActionsProcessorStep(
        enabled=config.use_relative_actions,
        exclude_joints=getattr(config, "relative_exclude_joints", []),
        action_names=getattr(config, "action_feature_names", None),
    )


def _tokenizer(config, name: str):
    return TokenizerProcessorStep(
        tokenizer_name=name, max_length=config.tokenizer_max_length, padding_side="right", padding="max_length"
    )


def _output_steps(steps, config, relative):
    return [
        steps.unnormalize,
        AbsoluteActionsProcessorStep(enabled=config.use_relative_actions, relative_step=relative),
        steps.to_cpu,
    ]
