"""A mixer's entry in the registry: its name, default model label, layer class and width options."""

from __future__ import annotations

import dataclasses


@dataclasses.dataclass(frozen=True)
class MixerSpec:
    name: str  # the value of SmolMambaConfig.temporal_mixer and of `smva train --mixer`
    label: str  # the default model label of a run
    summary: str  # one line: what mixes the action positions
    layer: type | None  # a MixerLayer class; None keeps lerobot's own self-attention layers (B0)
    # config field -> keyword of the layer class: the block's width options, recorded in the config
    options: dict[str, str] = dataclasses.field(default_factory=dict)
    mixes_time: bool = True  # False: position t's output depends on position t's input alone

    def build(self, config, d_model: int, eps: float, device=None, dtype=None):
        """The layer that replaces one expert self-attention decoder layer under `config`."""
        kwargs = {kw: int(getattr(config, field)) for field, kw in self.options.items()}
        return self.layer(d_model, eps=eps, device=device, dtype=dtype, **kwargs)
