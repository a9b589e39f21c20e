"""SmolMamba: lerobot's SmolVLA whose action expert mixes time with a registered mixer: attention (B0),
Mamba-1 (M1), or a control (see mixers/)."""

from .configuration_smolmamba import BACKBONE_SUBDIR, SmolMambaConfig, use_checkpoint_vlm, vlm_available
from .mixers import MIXERS
from .modeling_smolmamba import MambaMixerLayer, SmolMambaPolicy, SmolVLMWithMixerExpertModel
from .processor_smolmamba import make_smolmamba_pre_post_processors

__all__ = [
    "BACKBONE_SUBDIR",
    "MIXERS",
    "MambaMixerLayer",
    "SmolMambaConfig",
    "SmolMambaPolicy",
    "SmolVLMWithMixerExpertModel",
    "make_smolmamba_pre_post_processors",
    "use_checkpoint_vlm",
    "vlm_available",
]
