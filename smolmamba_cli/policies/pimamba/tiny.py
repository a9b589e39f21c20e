"""Tiny pi0 / pi0.5 models, built from lerobot's own classes at small sizes (tests, CPU smoke runs).

lerobot's configs name only the gemma_300m / gemma_2b variants and its PaliGemma builder fixes the vision
tower (SigLIP 400M, a 2048-wide projector) and the 257k vocabulary, so the smallest model it builds has
about 4.1B parameters. `build_tiny` runs lerobot's constructor on the meta device (no memory, well under a
second), then `shrink` rebuilds, with lerobot's classes, the two Gemmas, the vision tower and the
projections from small configs (`tiny_configs`). Nothing of lerobot's modules is patched.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
from collections.abc import Callable, Iterator

from torch import nn


@dataclasses.dataclass(frozen=True)
class TinySizes:
    # lerobot's joint attention reshapes to 8 heads (compute_layer_complete): both Gemmas keep 8 heads.
    vlm_width: int = 32
    vlm_mlp: int = 64
    expert_width: int = 16
    expert_mlp: int = 32
    depth: int = 2  # both Gemmas: lerobot zips their layers
    heads: int = 8
    head_dim: int = 8
    vision_width: int = 32
    vision_mlp: int = 64
    vision_depth: int = 1
    vision_heads: int = 2
    patch: int = 8
    vocab: int = 512  # above the tiny tokenizer's ids (tests pass token ids or that tokenizer)


TINY = TinySizes()
TINY_IMAGE = 32  # image_resolution of the tiny preset: 16 patches per camera


def tiny_configs(vlm_config, expert_config, sizes: TinySizes = TINY):
    """Small copies of a built model's PaliGemma and expert Gemma configs (transformers config objects)."""
    vlm, expert = copy.deepcopy(vlm_config), copy.deepcopy(expert_config)
    text, vision = vlm.text_config, vlm.vision_config
    for cfg, width, mlp in ((text, sizes.vlm_width, sizes.vlm_mlp), (expert, sizes.expert_width, sizes.expert_mlp)):
        cfg.hidden_size, cfg.intermediate_size, cfg.num_hidden_layers = width, mlp, sizes.depth
        cfg.num_attention_heads, cfg.num_key_value_heads, cfg.head_dim = sizes.heads, 1, sizes.head_dim
        cfg.vocab_size = sizes.vocab
        if getattr(cfg, "use_adarms", False):
            cfg.adarms_cond_dim = width
    vision.hidden_size, vision.intermediate_size = sizes.vision_width, sizes.vision_mlp
    vision.num_hidden_layers, vision.num_attention_heads = sizes.vision_depth, sizes.vision_heads
    vision.patch_size, vision.projection_dim = sizes.patch, sizes.vlm_width
    vlm.image_token_index = sizes.vocab - 1
    vlm.vocab_size = sizes.vocab
    return vlm, expert


def shrink(model: nn.Module, precision: str, sizes: TinySizes = TINY) -> None:
    """Rebuild a meta-built PI0Pytorch / PI05Pytorch (in place, on the CPU) at `sizes`."""
    from lerobot.policies.pi_gemma import PaliGemmaForConditionalGenerationWithPiGemma, PiGemmaForCausalLM

    pwe = model.paligemma_with_expert
    old_width = pwe.gemma_expert.config.hidden_size
    vlm, expert = tiny_configs(pwe.paligemma.config, pwe.gemma_expert.config, sizes)
    with torch_device("cpu"):
        pwe.paligemma = PaliGemmaForConditionalGenerationWithPiGemma(config=vlm)
        pwe.gemma_expert = PiGemmaForCausalLM(config=expert)
        pwe.gemma_expert.model.embed_tokens = None  # as lerobot: the expert reads embeddings
        # The projections around the expert (action in/out, state, time MLPs): widths in units of the expert's.
        for name, child in list(model.named_children()):
            if isinstance(child, nn.Linear):
                resize = lambda d: d // old_width * sizes.expert_width if d % old_width == 0 else d
                setattr(model, name, nn.Linear(resize(child.in_features), resize(child.out_features)))
    pwe.to_bfloat16_for_selected_params(precision)
    pwe._set_requires_grad()
    left = [n for n, t in [*model.named_parameters(), *model.named_buffers()] if t.is_meta]
    if left:
        raise RuntimeError(f"tiny build left meta tensors: {left[:3]}")


@contextlib.contextmanager
def torch_device(device: str) -> Iterator[None]:
    import torch

    with torch.device(device):
        yield


def build_tiny(policy: nn.Module, init: Callable[[], None], config, sizes: TinySizes = TINY) -> None:
    """Build `policy` tiny: run its lerobot `__init__` (`init`, which builds `config`'s paper-size model) on
    the meta device, `shrink` its model, and move it to config.device. lerobot's __init__ moves the model
    to config.device, "meta" meanwhile (the config's own validation knows no meta device)."""
    device = config.device
    config.device = "meta"
    try:
        with torch_device("meta"):
            init()
    finally:
        config.device = device
    shrink(policy.model, config.dtype, sizes)
    policy.to(device)


def tiny_lerobot_policy(policy_cls: type, config, sizes: TinySizes = TINY):
    """lerobot's own policy class (PI0Policy, PI05Policy) built tiny: the reference the tests compare with."""
    policy = policy_cls.__new__(policy_cls)
    build_tiny(policy, lambda: policy_cls.__init__(policy, config), config, sizes)
    return policy
