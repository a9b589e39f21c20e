"""Chunks of an rtc cell: lerobot's real-time chunking (lerobot.policies.rtc) on a loaded ChunkPolicy.

RTC generates chunk k as an inpainting of the previous chunk's actions that are still to run: at each
denoising step lerobot's RTCProcessor pulls the velocity towards those left-over actions, with weight 1
over the first `inference_delay` positions (the actions executed while the chunk is computed), falling to
0 at the end of the overlap (our `rtc_overlap`, RTC's `execution_horizon`; not our N). Nothing of that is
reimplemented here: SmolVLA's predict_action_chunk runs it when the policy's config carries an enabled
RTCConfig.

What lerobot 0.6.1 differentiates: its guidance is the vector-Jacobian product of x1 = x_t - t * v_t with
respect to x_t, but x_t is made to require grad after v_t is computed, so the product does not pass
through the expert and equals the weighted error itself. The weights get no gradient either, so they are
frozen for the call: the expert's forward builds no graph and runs as in every other cell (on the CPU,
M1's fused scan; the scan the protocol's device names). Were RTC to differentiate through the expert, x_t
requiring grad would still route M1's scan to its autograd path (selective_scan, cpu_fused.applies).
"""

from __future__ import annotations

import contextlib
import dataclasses
from collections.abc import Iterator

import numpy as np

from ..libero.env import batch_row
from .spec import Rtc


def rtc_protocol(settings: Rtc) -> dict:
    """The protocol's `rtc` field: RTC's settings under our names (lerobot's version is in `versions`)."""
    return dataclasses.asdict(settings)


def rtc_config(settings: Rtc):
    """lerobot's enabled RTCConfig for these settings."""
    from lerobot.configs import RTCAttentionSchedule
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    return RTCConfig(
        enabled=True,
        prefix_attention_schedule=RTCAttentionSchedule[settings.schedule.upper()],
        max_guidance_weight=settings.guidance,
        execution_horizon=settings.rtc_overlap,
    )


@contextlib.contextmanager
def rtc_enabled(policy, settings: Rtc) -> Iterator[None]:
    """Within the block, `policy` (a SmolVLAPolicy) generates with RTC under `settings`, its weights frozen
    (see the module's docstring); after it, its config, RTC processor and weights' requires_grad are as
    they were."""
    from ..policies.smolmamba.frozen import frozen_weights

    saved = policy.config.rtc_config, policy.rtc_processor, policy.model.rtc_processor
    policy.config.rtc_config = rtc_config(settings)
    policy.init_rtc_processor()  # builds the processor and hands it to the flow-matching model
    try:
        with frozen_weights(policy):
            yield
    finally:
        # Set back by hand: init_rtc_processor without a config would leave the model's processor in place.
        policy.config.rtc_config, policy.rtc_processor, policy.model.rtc_processor = saved


def rtc_chunks(chunk_policy, batch: dict, noise, left_over: list, delay: int, settings: Rtc):
    """Each row's chunk generated with RTC: (B, chunk_size, action_dim) env actions, like ChunkPolicy, and
    each row's model-space chunk (chunk_size, action_dim), the policy's output before its postprocessor,
    for the next call's `left_over`.

    left_over[i]: row i's previous model-space actions from this call's observation on, (T, action_dim);
    None for a first call, which is generated as lerobot generates one with no previous chunk (unguided).
    delay: RTC's inference_delay, the left-over actions that run while this chunk is computed (0..chunk).
    Each row is computed on its own, as ChunkPolicy's exact batching does. Not under inference mode: RTC
    enables grad inside its step, which tensors made in inference mode refuse.
    """
    import torch

    policy = chunk_policy.policy
    if not 0 <= delay <= chunk_policy.chunk_size:
        raise ValueError(f"RTC's inference delay must be within 0..{chunk_policy.chunk_size}, got {delay}")
    if len(left_over) != len(noise):
        raise ValueError(f"{len(noise)} rows need as many left-overs, got {len(left_over)}")
    device = next(policy.parameters()).device
    actions, raws = [], []
    with torch.no_grad(), rtc_enabled(policy, settings):
        for i, prev in enumerate(left_over):
            one = batch_row(batch, i)
            raw = policy.predict_action_chunk(
                chunk_policy.preprocessor(one),
                noise=noise[i : i + 1].to(device),
                inference_delay=delay,
                prev_chunk_left_over=None if prev is None else prev[None].to(device),
            )
            raws.append(raw[0])
            actions.append(chunk_policy.postprocessor(raw).float().cpu().numpy())
    return np.concatenate(actions), raws


__all__ = ["rtc_chunks", "rtc_config", "rtc_enabled", "rtc_protocol"]
