"""The action block of a pi0 / pi0.5 expert, changed along the study's two axes.

`convert(model, config)` turns a PI0Pytorch / PI05Pytorch's `PaliGemmaWithExpertModel` (in place) into
this module's subclass of it, which

- masks the action-to-action block of the attention mask it is given ("full" leaves it: lerobot's), in
  both of lerobot's paths: the joint training forward and the KV-cached denoising step;
- runs an `ActionMixerBlock` over the action positions before every expert layer, when the config adds a
  mixer: in the joint forward by its own loop over lerobot's `compute_layer_complete`, in the cached
  denoising step by a forward pre-hook on each expert decoder layer (lerobot's PiGemmaModel loop calls
  them). With no mixer, lerobot's forward runs as it is.
"""

from __future__ import annotations

import functools

import torch
from lerobot.policies.pi0 import modeling_pi0
from lerobot.policies.pi05 import modeling_pi05
from lerobot.policies.pi_gemma import PiGemmaRMSNorm, _gated_residual, layernorm_forward
from lerobot.utils.constants import OPENPI_ATTENTION_MASK_VALUE
from torch import nn

from ..smolmamba.mixers import get as mixer_spec


def allowed_actions(kind: str, chunk: int, device=None) -> torch.Tensor | None:
    """(chunk, chunk) bool: which actions (columns) an action (row) may attend to; None for "full"."""
    if kind == "full":
        return None
    ones = torch.ones(chunk, chunk, dtype=torch.bool, device=device)
    return torch.tril(ones) if kind == "causal" else torch.eye(chunk, dtype=torch.bool, device=device)


def mask_actions(attention_mask: torch.Tensor, allowed: torch.Tensor | None) -> torch.Tensor:
    """lerobot's additive 4D mask with the action block (its last rows and columns, in both paths) masked."""
    if allowed is None:
        return attention_mask
    c = allowed.shape[0]
    out = attention_mask.clone()
    out[..., -c:, -c:] = torch.where(allowed, out[..., -c:, -c:], OPENPI_ATTENTION_MASK_VALUE)
    return out


class ActionMixerBlock(nn.Module):
    """`x + gate * mixer(norm(x, t))` over the last `chunk` positions of the expert stream (the actions).

    The norm is lerobot's PiGemmaRMSNorm: time-conditioned (scale, shift, gate from the flow time) when the
    expert's own norms are (pi0.5), Gemma's RMSNorm otherwise (pi0). "bidirectional" adds a second mixer
    run over the reversed actions. Each mixer's output projection starts at zero, so a converted model starts
    out equal to the masked unconverted one."""

    def __init__(self, config, d_model: int, eps: float, cond_dim: int | None, device=None, dtype=None):
        super().__init__()
        self.chunk = config.chunk_size
        self.norm = PiGemmaRMSNorm(d_model, eps=eps, cond_dim=cond_dim).to(device=device)
        count = 2 if config.mixer_direction == "bidirectional" else 1
        self.mixers = nn.ModuleList(
            [_zero_out(_mixer(config, d_model, eps, device, dtype), d_model) for _ in range(count)]
        )

    def forward(self, hidden: torch.Tensor, cond: torch.Tensor | None = None) -> torch.Tensor:
        actions = hidden[:, -self.chunk :]
        normed, gate = layernorm_forward(self.norm, actions, cond)
        mixed = self.mixers[0](normed)
        if len(self.mixers) == 2:
            mixed = mixed + self.mixers[1](normed.flip(1)).flip(1)
        return torch.cat([hidden[:, : -self.chunk], _gated_residual(actions, mixed.to(actions.dtype), gate)], dim=1)


def _mixer(config, d_model, eps, device, dtype) -> nn.Module:
    # The registry's block brings its own norm; the pi block keeps only its mixer (lerobot's norm instead).
    return mixer_spec(config.temporal_mixer).build(config, d_model, eps, device=device, dtype=dtype).mixer


def _zero_out(mixer: nn.Module, d_model: int) -> nn.Module:
    outs = [m for m in mixer.modules() if isinstance(m, nn.Linear) and m.out_features == d_model]
    if not outs:
        raise ValueError(f"{type(mixer).__name__} has no output projection to start at zero")
    with torch.no_grad():
        outs[-1].weight.zero_()
        if outs[-1].bias is not None:
            outs[-1].bias.zero_()
    return mixer


class ActionAxesExpert:
    """What both families' PaliGemmaWithExpertModel subclasses add (see the module docstring)."""

    compute_layer = None  # the family's compute_layer_complete (pi0 and pi0.5 each have their own)
    allowed: torch.Tensor | None
    action_mixers: nn.ModuleList | None

    def forward(
        self,
        attention_mask=None,
        position_ids=None,
        past_key_values=None,
        inputs_embeds=None,
        use_cache=None,
        adarms_cond=None,
    ):
        if inputs_embeds[1] is not None:  # a pass with actions: the action block is masked
            attention_mask = mask_actions(
                attention_mask, self.allowed.to(attention_mask.device) if self.allowed is not None else None
            )
        if self.action_mixers is None or inputs_embeds[0] is None or inputs_embeds[1] is None:
            # No mixer, the prefix alone, or cached denoising (the layers' pre-hooks mix): lerobot's forward.
            return super().forward(attention_mask, position_ids, past_key_values, inputs_embeds, use_cache, adarms_cond)
        return self._joint_forward(attention_mask, position_ids, inputs_embeds, adarms_cond or [None, None])

    def _joint_forward(self, attention_mask, position_ids, inputs_embeds, adarms_cond):
        lm = self.paligemma.model.language_model
        checkpointed = self.gemma_expert.model.gradient_checkpointing and self.training
        for block, layers in zip(self.action_mixers, zip(lm.layers, self.gemma_expert.model.layers, strict=True)):
            step = functools.partial(self._mixed_layer, block, layers=layers, rotary_emb=lm.rotary_emb)
            args = (inputs_embeds, attention_mask, position_ids, adarms_cond)
            inputs_embeds = (
                torch.utils.checkpoint.checkpoint(step, *args, use_reentrant=False, preserve_rng_state=False)
                if checkpointed
                else step(*args)
            )
        norms = (lm.norm, self.gemma_expert.model.norm)
        outputs = [layernorm_forward(norm, h, cond)[0] for norm, h, cond in zip(norms, inputs_embeds, adarms_cond)]
        return outputs, None

    def _mixed_layer(self, block, inputs_embeds, attention_mask, position_ids, adarms_cond, layers, rotary_emb):
        mixed = [inputs_embeds[0], block(inputs_embeds[1], adarms_cond[1])]
        return type(self).compute_layer(mixed, attention_mask, position_ids, adarms_cond, layers, rotary_emb)


def _mix_before_layer(block: ActionMixerBlock, _layer, args, kwargs):
    # Cached denoising: lerobot's PiGemmaModel calls each expert layer with the stream first.
    hidden, *rest = args if args else (kwargs.pop("hidden_states"),)
    return (block(hidden, kwargs.get("adarms_cond")), *rest), kwargs


class PI0ActionExpert(ActionAxesExpert, modeling_pi0.PaliGemmaWithExpertModel):
    compute_layer = staticmethod(modeling_pi0.compute_layer_complete)


class PI05ActionExpert(ActionAxesExpert, modeling_pi05.PaliGemmaWithExpertModel):
    compute_layer = staticmethod(modeling_pi05.compute_layer_complete)


_EXPERT_CLASSES = {
    modeling_pi0.PaliGemmaWithExpertModel: PI0ActionExpert,
    modeling_pi05.PaliGemmaWithExpertModel: PI05ActionExpert,
}


def convert(model: nn.Module, config) -> nn.Module:
    """Give a PI0Pytorch / PI05Pytorch `model` the action mask and mixer blocks of `config` (in place)."""
    pwe = model.paligemma_with_expert
    pwe.__class__ = _EXPERT_CLASSES[type(pwe)]
    pwe.allowed = allowed_actions(config.action_mask, config.chunk_size)
    pwe.action_mixers = None
    if config.adds_mixer:
        expert = pwe.gemma_expert.model
        ref = expert.layers[0].self_attn.q_proj.weight
        cond_dim = expert.config.adarms_cond_dim if getattr(expert.config, "use_adarms", False) else None
        pwe.action_mixers = nn.ModuleList(
            ActionMixerBlock(
                config, expert.config.hidden_size, expert.config.rms_norm_eps, cond_dim, ref.device, ref.dtype
            )
            for _ in expert.layers
        )
        for block, layer in zip(pwe.action_mixers, expert.layers):
            layer.register_forward_pre_hook(functools.partial(_mix_before_layer, block), with_kwargs=True)
    return model
