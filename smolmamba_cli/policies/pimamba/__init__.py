"""PiMamba: lerobot's pi0 and pi0.5 with the study's axes, what the action tokens see of each other
(`action_mask`) and a mixer of the registry over them before each expert layer (`temporal_mixer`,
`mixer_direction`)."""

from .configuration_pimamba import ACTION_MASKS, MIXER_DIRECTIONS, PI0MambaConfig, PI05MambaConfig
from .modeling_pimamba import MIXER_PREFIX, PI0MambaPolicy, PI05MambaPolicy
from .processor_pimamba import make_pi0mamba_pre_post_processors, make_pi05mamba_pre_post_processors

__all__ = [
    "ACTION_MASKS",
    "MIXER_DIRECTIONS",
    "MIXER_PREFIX",
    "PI05MambaConfig",
    "PI05MambaPolicy",
    "PI0MambaConfig",
    "PI0MambaPolicy",
    "make_pi05mamba_pre_post_processors",
    "make_pi0mamba_pre_post_processors",
]
