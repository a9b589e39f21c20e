"""Our Mamba-1 block (mamba.py) as transformers' ``MambaMixer``: the same parameter names and shapes, so
a state dict loads either way (tests/test_mamba.py checks both ways; benchmarks/bench_mamba.py times
the two on the same weights)."""

from transformers import MambaConfig
from transformers.models.mamba.modeling_mamba import MambaMixer

from .mamba import Mamba


def transformers_mixer(block: Mamba) -> MambaMixer:
    """A freshly initialized ``MambaMixer`` of the block's sizes and biases, on its device and in its dtype;
    ``mixer.load_state_dict(block.state_dict())`` then gives it the block's weights."""
    config = MambaConfig(
        hidden_size=block.d_model,
        state_size=block.d_state,
        conv_kernel=block.d_conv,
        expand=block.expand,
        time_step_rank=block.dt_rank,
        use_bias=block.in_proj.bias is not None,
        use_conv_bias=block.conv1d.bias is not None,
        hidden_act="silu",
    )
    weight = block.in_proj.weight
    return MambaMixer(config, layer_idx=0).to(device=weight.device, dtype=weight.dtype)
