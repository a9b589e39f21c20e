"""SmolMamba policy: lerobot's SmolVLAPolicy whose action expert mixes time with a mixer of the registry.

Nothing of lerobot is copied: `SmolMambaPolicy` subclasses `SmolVLAPolicy`, and for any mixer but
attention it turns the policy's `SmolVLMWithExpertModel` into a `SmolVLMWithMixerExpertModel` (same
object, new class) whose two overridden hooks make lerobot's unchanged `forward` loop run the mixer's
block on the expert stream at the self-attention layer indices:

- `get_model_layers` reports no expert layer at those indices, so lerobot's loop passes the expert
  stream through untouched there (it only runs the VLM layer's o_proj/MLP for the prefix), and
  `forward_attn_layer` computes attention over the prefix only;
- `forward_attn_layer` applies the mixer block to the expert stream first (in the list that lerobot's
  loop reads back), then lets lerobot run the frozen VLM layer over the prefix, which fills the prefix
  KV cache exactly as for B0 (the cross-attention layers read those keys/values).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy
from lerobot.policies.smolvla.smolvlm_with_expert import SmolVLMWithExpertModel
from torch import nn

from . import mixers
from .configuration_smolmamba import SmolMambaConfig, use_checkpoint_vlm
from .frozen import frozen_weights
from .mixers.mamba import MambaMixerLayer

__all__ = ["MambaMixerLayer", "SmolMambaPolicy", "SmolVLMWithMixerExpertModel"]


class SmolVLMWithMixerExpertModel(SmolVLMWithExpertModel):
    """lerobot's VLM + action expert with mixer layers in place of the expert's self-attention layers.

    Build it with `convert(model, make_layer)` from an existing `SmolVLMWithExpertModel`.
    """

    # VLM layer index -> index in lm_expert.layers of the mixer layer used there (set by convert).
    mixer_layers: dict[int, int]

    @classmethod
    def convert(
        cls, model: SmolVLMWithExpertModel, make_layer: Callable[..., nn.Module]
    ) -> SmolVLMWithMixerExpertModel:
        """Turn `model` (in place) into this class, replacing every expert self-attention decoder layer by
        `make_layer(d_model, eps, device, dtype)`."""
        if isinstance(model, cls):
            return model
        n = model.self_attn_every_n_layers
        if "cross" not in model.attention_mode or n <= 0:
            raise ValueError("a mixer needs attention_mode 'cross_attn' and self_attn_every_n_layers > 0")
        # Which expert layer lerobot's forward uses at each VLM layer index (None: none there).
        expert_at = SmolVLMWithExpertModel.get_model_layers(model, [model.get_vlm_model().text_model, model.lm_expert])[
            1
        ]
        index_of = {id(layer): k for k, layer in enumerate(model.lm_expert.layers)}
        eps = model.lm_expert.config.rms_norm_eps
        mixer_layers: dict[int, int] = {}
        for k, layer in enumerate(list(model.lm_expert.layers)):
            if k % n != 0:  # a cross-attention layer (lerobot reshaped its k/v projections): kept
                continue
            vlm_indices = [i for i, e in enumerate(expert_at) if e is not None and index_of[id(e)] == k]
            for i in vlm_indices:
                if i % n != 0:
                    raise ValueError(
                        f"expert layer {k} is a self-attention layer but runs at VLM layer {i}, which lerobot "
                        "treats as cross-attention; use num_expert_layers = num_vlm_layers (the default)"
                    )
            ref = next(layer.parameters())
            model.lm_expert.layers[k] = make_layer(model.expert_hidden_size, eps, ref.device, ref.dtype)
            for i in vlm_indices:
                mixer_layers[i] = k
        model.__class__ = cls
        model.mixer_layers = mixer_layers
        return model

    def get_model_layers(self, models: list) -> list:
        vlm_layers, expert_layers = super().get_model_layers(models)
        # No expert layer at the mixer indices: lerobot's loop then leaves the expert stream as it is
        # (our forward_attn_layer has already mixed it) and attends over the prefix only.
        expert_layers = [None if i in self.mixer_layers else layer for i, layer in enumerate(expert_layers)]
        return [vlm_layers, expert_layers]

    def forward(self, attention_mask=None, position_ids=None, past_key_values=None, inputs_embeds=None, use_cache=None):
        # forward_attn_layer replaces the expert stream inside the list; work on a copy of the caller's.
        return super().forward(
            attention_mask=attention_mask,
            position_ids=position_ids,
            past_key_values=past_key_values,
            inputs_embeds=list(inputs_embeds),
            use_cache=use_cache,
        )

    def forward_attn_layer(self, model_layers, inputs_embeds, layer_idx, *args, past_key_values=None, **kwargs):
        # SmolVLA's other arguments (position_ids, attention_mask, batch_size, head_dim, use_cache) pass through;
        # lerobot's loop gives past_key_values by keyword.
        k = self.mixer_layers.get(layer_idx)
        if k is not None:
            if inputs_embeds[1] is not None:
                # lerobot's forward loop reads the expert stream back from this same list object after this
                # call; with no expert layer at this index it passes the stream on unchanged, i.e. as mixed here.
                inputs_embeds[1] = self.lm_expert.layers[k](inputs_embeds[1])
            if inputs_embeds[0] is None:  # denoising with a filled prefix cache: nothing to attend over
                return [None], past_key_values
        # Attention layers as SmolVLA's; at a mixer index the frozen VLM layer still runs over the prefix
        # (and fills the same KV cache as B0 at prefill).
        return super().forward_attn_layer(
            model_layers, inputs_embeds, layer_idx, *args, past_key_values=past_key_values, **kwargs
        )


class SmolMambaPolicy(SmolVLAPolicy):
    """SmolVLA (temporal_mixer="attention", B0) or SmolVLA with another mixer's action expert ("mamba": M1)."""

    config_class = SmolMambaConfig
    name = "smolmamba"

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path, *, config: SmolMambaConfig | None = None, **kwargs):
        """lerobot's loader (lerobot-eval, lerobot-train, the robot tools: `--policy.path=CHECKPOINT`),
        offline for a local checkpoint: see `use_checkpoint_vlm`."""
        if Path(pretrained_name_or_path).is_dir():
            if config is None:
                from lerobot.configs import PreTrainedConfig

                config = PreTrainedConfig.from_pretrained(pretrained_name_or_path)
            use_checkpoint_vlm(config, Path(pretrained_name_or_path))
        return super().from_pretrained(pretrained_name_or_path, config=config, **kwargs)

    def predict_action_chunk(self, batch, noise=None, **kwargs):
        """SmolVLA's, with the weights frozen under RTC (lerobot-rollout's RTC engine calls it on a policy
        whose weights require grad): M1 keeps its fused scan and the result of smva's own RTC cells."""
        if not self._rtc_enabled():
            return super().predict_action_chunk(batch, noise, **kwargs)
        with frozen_weights(self):
            return super().predict_action_chunk(batch, noise, **kwargs)

    def __init__(self, config: SmolMambaConfig, **kwargs):
        super().__init__(config, **kwargs)
        spec = mixers.get(config.temporal_mixer)
        if spec.layer is not None:
            SmolVLMWithMixerExpertModel.convert(
                self.model.vlm_with_expert,
                lambda d_model, eps, device, dtype: spec.build(config, d_model, eps, device=device, dtype=dtype),
            )
