"""Configuration of SmolMamba: SmolVLA's configuration plus the choice of temporal mixer."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from lerobot.configs import PreTrainedConfig
from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig

from .mixers import get as mixer_spec
from .mixers.widths import MixerWidths

# A checkpoint keeps the VLM's config, processor and tokenizer (no weights) here, so that it loads offline.
BACKBONE_SUBDIR = "vlm_backbone"


@PreTrainedConfig.register_subclass("smolmamba")
@dataclass
class SmolMambaConfig(SmolVLAConfig, MixerWidths):
    """SmolVLA with a choice of temporal mixer for the action expert's self-attention layers.

    temporal_mixer="attention" is exactly lerobot's SmolVLA (model B0). Any other mixer of the registry
    (`mixers/`) replaces every self-attention decoder layer of the expert (expert layer i with
    i % self_attn_every_n_layers == 0) by its pre-norm residual block over the action positions, e.g.
    "mamba" (model M1) by `x + Mamba(RMSNorm(x))`; the cross-attention layers, the frozen VLM, the
    projections, the loss and the sampler are unchanged. Each block's width options are fields here
    (prefixed by its mixer's name, gdn_ for gated-deltanet), so that a checkpoint's config.json rebuilds
    the same blocks.
    """

    temporal_mixer: str = "attention"

    def __post_init__(self):
        super().__post_init__()
        spec = mixer_spec(self.temporal_mixer)
        if spec.layer is not None:
            if "cross" not in self.attention_mode or self.self_attn_every_n_layers <= 0:
                raise ValueError(
                    f"temporal_mixer={self.temporal_mixer!r} replaces the expert's interleaved self-attention "
                    "layers: it needs attention_mode='cross_attn' and self_attn_every_n_layers > 0"
                )
            self.check_widths(self.temporal_mixer)


def vlm_available(name: str) -> bool:
    """Whether the VLM `name` (a local dir or a hub id) can be loaded here: a dir, or a hub id in the cache."""
    if Path(name).expanduser().is_dir():
        return (Path(name).expanduser() / "config.json").is_file()
    if name.startswith((".", "/", "~")):
        return False
    try:  # a hub id: usable only if it is in the local cache (or the hub is reachable)
        import contextlib
        import io

        from transformers import AutoConfig

        from ...hub import hub_problem

        hub_problem()  # a hub that does not answer: offline at once, not after five retries
        with contextlib.redirect_stdout(io.StringIO()):
            AutoConfig.from_pretrained(name)
        return True
    except Exception:
        return False


def use_checkpoint_vlm(config: SmolMambaConfig, checkpoint: Path) -> None:
    """Point a config read from a checkpoint dir at a VLM that loads offline, and load no VLM weights.

    model.safetensors holds every weight, the VLM's included; the VLM's config and tokenizer come from the
    named VLM when it is available, else from the copy the checkpoint keeps in BACKBONE_SUBDIR."""
    config.load_vlm_weights = False
    if not vlm_available(config.vlm_model_name):
        copy = Path(checkpoint) / BACKBONE_SUBDIR
        if not (copy / "config.json").is_file():
            raise FileNotFoundError(
                f"VLM {config.vlm_model_name!r} of checkpoint {checkpoint} is not available offline and no copy is kept"
            )
        config.vlm_model_name = str(copy)
