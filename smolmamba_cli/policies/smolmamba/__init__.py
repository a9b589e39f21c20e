"""SmolMamba: lerobot's SmolVLA whose action expert mixes time with attention (B0) or Mamba-1 (M1)."""

from .configuration_smolmamba import MIXERS, SmolMambaConfig
from .modeling_smolmamba import MambaMixerLayer, SmolMambaPolicy, SmolVLMWithMambaExpertModel

__all__ = ["MIXERS", "MambaMixerLayer", "SmolMambaConfig", "SmolMambaPolicy", "SmolVLMWithMambaExpertModel"]
