"""Fine-tuning a pi model from pretrained weights (`smva train --init PATH|HUB_ID`).

The policy is built converted (its cell's mask and mixer), then the pretrained weights are loaded as
lerobot's PI0Policy / PI05Policy.from_pretrained reads them (its `_fix_pytorch_state_dict_keys`, then the
"model." prefix). lerobot only prints the keys that did not load; here any key missing or unexpected,
other than the new mixer's, is an error. The mixers' output projections start at zero, so the converted
model starts out equal to the masked pretrained one.
"""

from __future__ import annotations

from pathlib import Path

from ..errors import UserError, param

WEIGHTS_FILE = "model.safetensors"


def init_file(source: str) -> Path:
    """The weights file of `source`: a local checkpoint (a pretrained_model dir or a training output) or a hub
    id, from the hub cache when offline; UserError if there is none."""
    from .checkpoints import resolve_checkpoint

    if Path(source).expanduser().exists():
        return resolve_checkpoint(source) / WEIGHTS_FILE
    from huggingface_hub import hf_hub_download
    from huggingface_hub.errors import HFValidationError

    try:
        return Path(hf_hub_download(source, WEIGHTS_FILE))
    except HFValidationError:
        raise UserError(f"{param('init')} {source}: not a local checkpoint, nor a hub id") from None
    except Exception as exc:  # offline and not cached, unknown repo, no such file: the hub's one line
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(
            f"{param('init')} {source}: no {WEIGHTS_FILE} (not local, not in the hub cache: {first})"
        ) from None


def load_init(policy, weights: Path) -> None:
    """Load `weights` into a pi policy built at its cell; UserError naming the first key that does not fit."""
    from safetensors.torch import load_file

    from ..policies.pimamba.modeling_pimamba import MIXER_PREFIX
    from .pi import family_of

    state = policy._fix_pytorch_state_dict_keys(load_file(str(weights)), policy.config)
    state = {k if k.startswith("model.") else f"model.{k}": v for k, v in state.items()}
    try:
        missing, unexpected = policy.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # a tensor of another shape: another size or family
        detail = next((line.strip() for line in str(exc).splitlines() if "size mismatch" in line), str(exc))
        raise UserError(f"{param('init')} {weights.parent}: {detail}") from None
    missing = [k for k in missing if not k.startswith(MIXER_PREFIX)]
    for what, keys in (("missing", missing), ("unexpected", unexpected)):
        if keys:
            raise UserError(
                f"{param('init')} {weights.parent}: {len(keys)} {what} key(s) ({keys[0]}, ...): not a "
                f"{family_of(policy.config)} checkpoint of this size"
            )
