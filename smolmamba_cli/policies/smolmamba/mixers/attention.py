"""`attention` (model B0): lerobot's SmolVLA unchanged, causal self-attention over the action positions."""

from .spec import MixerSpec

SPEC = MixerSpec("attention", "B0", "causal self-attention (SmolVLA's own decoder layers)", None)
