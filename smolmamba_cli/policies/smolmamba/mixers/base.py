"""What every mixer layer shares: the pre-norm residual form `x + mixer(RMSNorm(x))` over the action positions."""

from __future__ import annotations

import logging
from typing import ClassVar

import torch
from torch import nn

log = logging.getLogger("smolmamba_cli.mixers")
_logged: set[str] = set()


def log_once(message: str) -> None:
    """One log line per message and process: which implementation of a mixer's scan runs."""
    if message not in _logged:
        _logged.add(message)
        log.info("%s", message)


def rms_norm(d_model: int, eps: float) -> nn.Module:
    """RMSNorm with a weight only, computed in float32 like the expert's own norms."""
    from transformers.models.llama.modeling_llama import LlamaRMSNorm

    return LlamaRMSNorm(d_model, eps=eps)


class MixerLayer(nn.Module):
    """A layer that takes the place of one expert self-attention decoder layer; `name` is its mixer's."""

    name: ClassVar[str]


class ResidualMixerLayer(MixerLayer):
    """Pre-norm residual block `x + mixer(RMSNorm(x))` over the sequence (action) dimension.

    It replaces a whole expert self-attention decoder layer (attention, MLP and both norms); subclasses
    build `mixer`, a causal (batch, L, d_model) -> (batch, L, d_model) map, from their width options.
    """

    def __init__(self, d_model: int, eps: float = 1e-5, device=None, dtype=None, **options):
        super().__init__()
        self.d_model = d_model
        self.norm = rms_norm(d_model, eps).to(device=device, dtype=dtype)
        self.mixer = self.make_mixer(d_model, device=device, dtype=dtype, **options)

    def make_mixer(self, d_model: int, device=None, dtype=None, **options) -> nn.Module:
        raise NotImplementedError

    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        hidden_states = hidden_states.to(self.norm.weight.dtype)
        return hidden_states + self.mixer(self.norm(hidden_states))
