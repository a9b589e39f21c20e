"""FLOPs of one policy call (one observation -> one action chunk), counted by torch.utils.flop_counter.

A call is two phases of lerobot's `VLAFlowMatching.sample_actions`: the VLM prefix (`embed_prefix`:
vision encoder, connector, language and state embeddings; then the prefix pass that fills the KV cache)
and the expert's `num_steps` denoising steps (`denoise_step`: the suffix embedding, the expert layers
over the cached prefix, the action projection). The expert's part is what FlopCounterMode counts inside
`denoise_step`; the prefix is the rest of the call.

What FlopCounterMode counts: matrix products, convolutions and attention kernels (2 FLOPs per
multiply-add). Elementwise work (norms, activations, softmax, a Mamba block's selective scan) is not
counted; it is a small share of a call and not what the chip's FLOP rate is quoted for.

`call_flops` counts a real forward of a loaded policy (a rollout's). `architecture_flops` counts a
model from its config alone (`smva params`, any preset, no weights), cheaply enough for a paper-size
model on a CPU: the model is built with zero weights without initialising them; the counted kernels are
not run, their outputs are left uninitialised at their real shape (the values mean nothing; the other
operations still run, so every shape and data-dependent branch is the real forward's); and one
denoising step is counted and multiplied by num_steps (every Euler step has the same shapes; the tests
check that this equals a real forward's count).
"""

from __future__ import annotations

import contextlib
import dataclasses

# An instruction from LIBERO-Spatial (task 0), the language `architecture_flops` gives the policy: the
# prefix's length, hence its FLOPs, depends on the instruction's tokens.
INSTRUCTION = "pick up the black bowl between the plate and the ramekin and place it on the plate"


@dataclasses.dataclass(frozen=True)
class CallFlops:
    """FLOPs of one policy call: the VLM prefix, the expert's denoising steps, and their sum."""

    prefix: int
    expert: int
    total: int

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


def _counter():
    """A FlopCounterMode that also counts the CPU's fused attention kernel, as it counts CUDA's (torch's
    registry lacks it, so CPU and GPU calls would differ by the attention FLOPs)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode, sdpa_flop_count

    def cpu_sdpa(query_shape, key_shape, value_shape, *args, out_shape=None, **kwargs) -> int:
        return sdpa_flop_count(query_shape, key_shape, value_shape)

    op = torch.ops.aten._scaled_dot_product_flash_attention_for_cpu
    return FlopCounterMode(display=False, custom_mapping={op: cpu_sdpa})


@contextlib.contextmanager
def _unfused():
    """M1's fused CPU forwards off: they run outside PyTorch's dispatcher, where the counter cannot see its
    convolution, so a count would depend on the device."""
    from ..policies.smolmamba import cpu_fused

    enabled, cpu_fused.ENABLED = cpu_fused.ENABLED, False
    try:
        yield
    finally:
        cpu_fused.ENABLED = enabled


def count_call(policy, batch: dict, noise) -> CallFlops:
    """Count one `predict_action_chunk(batch, noise=noise)` of `policy` (a SmolVLA-family policy) on a
    preprocessed batch of one observation; the call's result is discarded."""
    import torch

    if len(noise) != 1:
        raise ValueError(f"call FLOPs are counted on one observation, got noise for {len(noise)}")
    model = policy.model
    denoise = model.denoise_step
    steps: list[int] = []
    counter = _counter()

    def counted_step(*args, **kwargs):
        before = counter.get_total_flops()
        out = denoise(*args, **kwargs)
        steps.append(counter.get_total_flops() - before)
        return out

    # sample_actions calls self.denoise_step, so an instance attribute sees every step; one already there
    # (another tool's wrapper) is wrapped in turn and put back.
    own = vars(model).get("denoise_step")
    model.denoise_step = counted_step
    try:
        with _unfused(), torch.inference_mode(), counter:
            policy.predict_action_chunk(batch, noise=noise)
    finally:
        if own is None:
            del model.denoise_step
        else:
            model.denoise_step = own
    total, expert = counter.get_total_flops(), sum(steps)
    return CallFlops(prefix=total - expert, expert=expert, total=total)


def call_flops(chunk_policy, batch_one: dict, noise_one) -> CallFlops:
    """FLOPs of one call of a ChunkPolicy (anything with `.policy` and `.preprocessor`): `batch_one` is one
    env's policy inputs (as `ChunkPolicy.__call__` takes them), `noise_one` its (1, *noise_shape) noise.

    Runs one real forward; the policy keeps no state from it (its observation queue holds one step)."""
    policy = chunk_policy.policy
    device = next(policy.parameters()).device
    return count_call(policy, chunk_policy.preprocessor(dict(batch_one)), noise_one.to(device))


def architecture_flops(config, instruction: str = INSTRUCTION) -> CallFlops:
    """FLOPs of one call of the model `config` describes (no weights needed): one LIBERO observation (its two
    cameras at the config's image shape, the state, `instruction`) and zero noise."""
    import torch

    from .factory import make_processors
    from .pi import family_of, make_pi_processors
    from .tiny_backbone import build_tiny_backbone

    pi = family_of(config) != "smolvla"
    steps = "num_inference_steps" if pi else "num_steps"  # the two families name their Euler steps apart
    policy = (_zero_pi_policy if pi else _zero_policy)(dataclasses.replace(config, **{steps: 1}))
    stats = {  # pi0.5 normalises by quantiles
        key: {"mean": torch.zeros(n), "std": torch.ones(n), "q01": -torch.ones(n), "q99": torch.ones(n)}
        for key, n in (("observation.state", 8), ("action", 7))
    }
    # pi pads every prompt to tokenizer_max_length, so its count does not depend on the tokenizer: the local
    # tiny one stands in for PaliGemma's (gated).
    pre, _post = make_pi_processors(config, stats, str(build_tiny_backbone())) if pi else make_processors(config, stats)
    batch = {key: torch.zeros(1, *feature.shape) for key, feature in config.input_features.items()}
    batch["task"] = [instruction]
    noise = torch.zeros(1, config.chunk_size, config.max_action_dim)
    with _ShapeOnly():
        one_step = count_call(policy, pre(batch), noise)
    expert = one_step.expert * getattr(config, steps)
    return CallFlops(prefix=one_step.prefix, expert=expert, total=one_step.prefix + expert)


def _zero_policy(config):
    """The policy on the CPU with zero parameters, built without initialising them (accelerate's empty
    weights; buffers, such as position ids, are built for real)."""
    import torch
    from accelerate import init_empty_weights

    from ..policies.smolmamba import SmolMambaPolicy
    from .factory import quiet

    with init_empty_weights(include_buffers=False), quiet():
        policy = SmolMambaPolicy(config)
    for module in policy.modules():
        for name, param in module.named_parameters(recurse=False):
            if param.device.type == "meta":
                zeros = torch.zeros(param.shape, dtype=param.dtype)
                module._parameters[name] = torch.nn.Parameter(zeros, requires_grad=param.requires_grad)
    return policy.eval()


def _zero_pi_policy(config):
    """A pi policy built on the meta device (lerobot's paper size is 4B parameters), then its parameters
    made zeros that take no memory (one zero, broadcast) and its buffers real zeros."""
    import torch

    from .factory import make_policy

    policy = make_policy(config, "meta")
    for module in policy.modules():
        for name, param in module.named_parameters(recurse=False):
            if param.is_meta:
                zero = torch.zeros((), dtype=param.dtype).expand(param.shape)
                module._parameters[name] = torch.nn.Parameter(zero, requires_grad=False)
        for name, buffer in module.named_buffers(recurse=False):
            if buffer is not None and buffer.is_meta:
                module._buffers[name] = torch.zeros(buffer.shape, dtype=buffer.dtype)
    return policy.eval()


class _ShapeOnly:
    """A dispatch mode that answers each kernel the flop counter counts with an uninitialised tensor of its
    output's shape (computed on the meta device) instead of running it. Entered before the counter, so the
    counter sees the call first."""

    def __enter__(self):
        from torch.utils._python_dispatch import TorchDispatchMode

        counted = set(_counter().flop_registry)

        class Mode(TorchDispatchMode):
            def __torch_dispatch__(self, func, types, args=(), kwargs=None):
                kwargs = kwargs or {}
                if func.overloadpacket not in counted:
                    return func(*args, **kwargs)
                return _unrun(func, args, kwargs)

        self._mode = Mode()
        self._mode.__enter__()
        return self

    def __exit__(self, *exc):
        return self._mode.__exit__(*exc)


def _unrun(func, args, kwargs):
    import torch
    from torch.utils._pytree import tree_map

    device = next(a.device for a in args if isinstance(a, torch.Tensor))

    def to_meta(x):
        return x.to("meta") if isinstance(x, torch.Tensor) else x

    def materialize(x):
        if not isinstance(x, torch.Tensor):
            return x
        return torch.empty_strided(x.shape, x.stride(), dtype=x.dtype, device=device)

    return tree_map(materialize, func(*tree_map(to_meta, args), **tree_map(to_meta, kwargs)))
