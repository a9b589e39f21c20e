"""SmolMamba: lerobot's SmolVLA whose action expert mixes time with attention (B0) or Mamba-1 (M1)."""

from .configuration_smolmamba import BACKBONE_SUBDIR, MIXERS, SmolMambaConfig, use_checkpoint_vlm, vlm_available
from .modeling_smolmamba import MambaMixerLayer, SmolMambaPolicy, SmolVLMWithMambaExpertModel
from .processor_smolmamba import make_smolmamba_pre_post_processors

__all__ = [
    "BACKBONE_SUBDIR",
    "MIXERS",
    "MambaMixerLayer",
    "SmolMambaConfig",
    "SmolMambaPolicy",
    "SmolVLMWithMambaExpertModel",
    "make_smolmamba_pre_post_processors",
    "use_checkpoint_vlm",
    "vlm_available",
]
