"""Configuration of PiMamba: lerobot's pi0 / pi0.5 configuration plus the study's two axes.

- `action_mask`: what the action tokens see of each other in every expert layer (the image, prompt and
  state attention is lerobot's): "full" (lerobot's bidirectional action block), "causal" (action t sees
  actions <= t) or "none" (each action sees itself only).
- `temporal_mixer` (a mixer of the registry, policies/smolmamba/mixers) with `mixer_direction`: a pre-norm
  residual block over the action positions before every expert layer; "attention" adds none (lerobot's
  model). "bidirectional" runs a second scan over the reversed actions and adds the two.

With action_mask="full" and temporal_mixer="attention" the policy is lerobot's PI0Policy / PI05Policy.
`size` "tiny" builds small Gemma and vision configs (pimamba.tiny) for tests and CPU smoke runs.
"""

from __future__ import annotations

from dataclasses import dataclass

from lerobot.configs import PreTrainedConfig
from lerobot.policies.pi0.configuration_pi0 import PI0Config
from lerobot.policies.pi05.configuration_pi05 import PI05Config

from ..smolmamba.mixers import get as mixer_spec
from ..smolmamba.mixers.base import ResidualMixerLayer
from ..smolmamba.mixers.widths import MixerWidths

ACTION_MASKS = ("full", "causal", "none")
MIXER_DIRECTIONS = ("causal", "bidirectional")
SIZES = ("paper", "tiny")


@dataclass
class ActionAxes(MixerWidths):
    """The fields both families add to lerobot's config."""

    action_mask: str = "full"
    temporal_mixer: str = "attention"
    mixer_direction: str = "causal"
    size: str = "paper"

    def check_axes(self) -> None:
        for name, value, choices in (
            ("action_mask", self.action_mask, ACTION_MASKS),
            ("mixer_direction", self.mixer_direction, MIXER_DIRECTIONS),
            ("size", self.size, SIZES),
        ):
            if value not in choices:
                raise ValueError(f"{name} must be one of {', '.join(choices)}, got {value!r}")
        spec = mixer_spec(self.temporal_mixer)
        # The block is added before lerobot's layers, none removed: only a residual mixer's block fits.
        if spec.layer is not None and not issubclass(spec.layer, ResidualMixerLayer):
            raise ValueError(
                f"temporal_mixer={self.temporal_mixer!r} removes layers; pi0's expert layers also attend to the "
                "prefix and stay: the no-mixer cell is temporal_mixer='attention'"
            )
        if spec.layer is not None:
            self.check_widths(self.temporal_mixer)

    @property
    def adds_mixer(self) -> bool:
        return mixer_spec(self.temporal_mixer).layer is not None


@PreTrainedConfig.register_subclass("pi0mamba")
@dataclass
class PI0MambaConfig(PI0Config, ActionAxes):
    """lerobot's pi0 with the action mask and mixer axes."""

    def __post_init__(self):
        super().__post_init__()
        self.check_axes()


@PreTrainedConfig.register_subclass("pi05mamba")
@dataclass
class PI05MambaConfig(PI05Config, ActionAxes):
    """lerobot's pi0.5 with the action mask and mixer axes (its mixer block uses the time-conditioned norm)."""

    def __post_init__(self):
        super().__post_init__()
        self.check_axes()
