"""Offline SmolVLM backbone directories that lerobot's SmolVLA accepts (no hub, no weights).

`SmolVLAConfig(vlm_model_name=<dir>, load_vlm_weights=False)` needs a directory with exactly
`config.json` (a `SmolVLMConfig`), `processor_config.json`, `tokenizer.json` and `tokenizer_config.json`.
Two architectures are written by the same code:

- "tiny": a random few-hundred-kilobyte SmolVLM (llama text hidden 64, 4 layers; vision hidden 32,
  2 layers, 64x64 images) for tests and CPU smoke runs;
- "smolvlm2_500m": the real SmolVLM2-500M-Video-Instruct architecture (shipped in
  `presets/smolvlm2_500m.json`) with a stand-in WordLevel tokenizer, so the paper-size experts can be
  built offline on the meta device (parameter counts) or with random weights (benchmarks).

Both are written atomically (temporary directory, then rename), so concurrent builders are safe.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from importlib.resources import files
from pathlib import Path

from ..fileio import cache_root

REQUIRED_FILES = ("config.json", "processor_config.json", "tokenizer.json", "tokenizer_config.json")

ARCHS = ("tiny", "smolvlm2_500m")

# A few LIBERO-like instructions: the WordLevel vocabulary is trained on them (unknown words map to <unk>).
_SENTENCES = [
    "pick up the black bowl between the plate and the ramekin and place it on the plate",
    "pick up the black bowl next to the cookie box and place it on the plate",
    "pick up the black bowl on the wooden cabinet and place it on the plate",
    "pick up the alphabet soup and place it in the basket",
    "pick up the cream cheese and place it in the basket",
    "pick up the tomato sauce and place it in the basket",
    "pick up the ketchup and place it in the basket",
    "pick up the orange juice and place it in the basket",
    "pick up the milk and place it in the basket",
    "pick up the butter and place it in the basket",
    "pick up the salad dressing and place it in the basket",
    "pick up the bbq sauce and place it in the basket",
    "open the middle drawer of the cabinet",
    "open the top drawer and put the bowl inside",
    "put the bowl on the stove",
    "put the wine bottle on top of the cabinet",
    "put the cream cheese in the bowl",
    "put the bowl on top of the cabinet",
    "push the plate to the front of the stove",
    "turn on the stove",
    "put the wine bottle on the wine rack",
    "put both the alphabet soup and the tomato sauce in the basket",
    "put both the cream cheese box and the butter in the basket",
    "turn on the stove and put the moka pot on it",
    "put the black bowl in the bottom drawer of the cabinet and close it",
    "put the white mug on the left plate and put the yellow and white mug on the right plate",
    "pick up the book and place it in the back compartment of the caddy",
    "put the white mug on the plate and put the chocolate pudding to the right of the plate",
    "put both moka pots on the stove",
    "put the yellow and white mug in the microwave and close it",
]

_SPECIAL = {
    "unk_token": "<unk>",
    "pad_token": "<pad>",
    "bos_token": "<|im_start|>",
    "eos_token": "<end_of_utterance>",
}
_EXTRA_SPECIAL = {
    "fake_image_token": "<fake_token_around_image>",
    "image_token": "<image>",
    "global_image_token": "<global-img>",
    "end_of_utterance_token": "<end_of_utterance>",
    "video_token": "<video>",
}

TINY_CONFIG = {
    "model_type": "smolvlm",
    "scale_factor": 2,
    "tie_word_embeddings": False,
    "use_cache": True,
    "text_config": {
        "model_type": "llama",
        "hidden_size": 64,
        "intermediate_size": 128,
        "num_hidden_layers": 4,
        "num_attention_heads": 4,
        "num_key_value_heads": 2,
        "head_dim": 16,
        "hidden_act": "silu",
        "max_position_embeddings": 1024,
        "rms_norm_eps": 1e-5,
        "rope_theta": 100000,
        "attention_bias": False,
        "mlp_bias": False,
        "tie_word_embeddings": False,
    },
    "vision_config": {
        "model_type": "smolvlm_vision",
        "hidden_size": 32,
        "intermediate_size": 64,
        "num_hidden_layers": 2,
        "num_attention_heads": 2,
        "num_channels": 3,
        "image_size": 64,
        "patch_size": 8,
    },
    "processor": {"image_longest_edge": 64, "image_seq_len": 16},
}


def default_tiny_dir() -> Path:
    """Where the tiny backbone lives by default: `$SMVA_CACHE/tiny-smolvlm2` or `~/.cache/smva/...`."""
    return cache_root() / "tiny-smolvlm2"


def default_paper_arch_dir() -> Path:
    """Where the SmolVLM2-500M architecture stand-in (random weights, stand-in tokenizer) lives."""
    return cache_root() / "smolvlm2-500m-arch"


def arch_spec(arch: str) -> dict:
    """The SmolVLMConfig dict (plus a "processor" entry) of one architecture."""
    if arch == "tiny":
        return json.loads(json.dumps(TINY_CONFIG))
    if arch == "smolvlm2_500m":
        spec = json.loads(files("smolmamba_cli.experts").joinpath("presets/smolvlm2_500m.json").read_text())
        spec.pop("_comment", None)
        return spec
    from ..errors import UserError

    raise UserError(f"unknown backbone architecture {arch!r} (choose from {', '.join(ARCHS)})")


def _make_tokenizer():
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, trainers
    from transformers import PreTrainedTokenizerFast

    specials = list(dict.fromkeys([*_SPECIAL.values(), *_EXTRA_SPECIAL.values()]))
    tok = Tokenizer(models.WordLevel(unk_token=_SPECIAL["unk_token"]))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.train_from_iterator(_SENTENCES, trainers.WordLevelTrainer(special_tokens=specials, show_progress=False))
    return PreTrainedTokenizerFast(
        tokenizer_object=tok,
        extra_special_tokens=dict(_EXTRA_SPECIAL),
        model_max_length=2048,
        **_SPECIAL,
    )


def _is_complete(path: Path, spec: dict) -> bool:
    if not all((path / f).is_file() for f in REQUIRED_FILES):
        return False
    try:
        cfg = json.loads((path / "config.json").read_text())
    except (OSError, ValueError):
        return False
    text, vision = cfg.get("text_config", {}), cfg.get("vision_config", {})
    return (
        text.get("hidden_size") == spec["text_config"]["hidden_size"]
        and text.get("num_hidden_layers") == spec["text_config"]["num_hidden_layers"]
        and vision.get("hidden_size") == spec["vision_config"]["hidden_size"]
        and vision.get("image_size") == spec["vision_config"]["image_size"]
    )


def _write(target: Path, spec: dict) -> None:
    from transformers import SmolVLMConfig, SmolVLMImageProcessor, SmolVLMProcessor, SmolVLMVideoProcessor

    spec = dict(spec)
    proc = spec.pop("processor")
    tokenizer = _make_tokenizer()
    vocab = tokenizer.get_vocab()
    text = dict(spec.pop("text_config"))
    text.setdefault("vocab_size", max(len(vocab), 128))
    for key in ("pad_token_id", "bos_token_id", "eos_token_id"):
        if key not in text or text[key] is None or text[key] >= text["vocab_size"]:
            text[key] = tokenizer.convert_tokens_to_ids(_SPECIAL[key.replace("_id", "")])
    if "image_token_id" not in spec:
        spec["image_token_id"] = tokenizer.convert_tokens_to_ids(_EXTRA_SPECIAL["image_token"])
    spec.setdefault("pad_token_id", text["pad_token_id"])
    spec.setdefault("vocab_size", text["vocab_size"])
    config = SmolVLMConfig(text_config=text, vision_config=spec.pop("vision_config"), **spec)

    edge = {"longest_edge": proc["image_longest_edge"]}
    image_processor = SmolVLMImageProcessor(size=edge, max_image_size=edge, do_image_splitting=False, do_resize=True)
    video_processor = SmolVLMVideoProcessor(size=edge, max_image_size=edge, do_image_splitting=False)
    processor = SmolVLMProcessor(
        image_processor=image_processor,
        tokenizer=tokenizer,
        video_processor=video_processor,
        image_seq_len=proc["image_seq_len"],
    )
    config.save_pretrained(target)
    processor.save_pretrained(target)
    tokenizer.save_pretrained(target)
    # Keep exactly the files lerobot needs (tokenizer.save_pretrained may add special_tokens_map.json, ...).
    for p in target.iterdir():
        if p.name not in REQUIRED_FILES:
            shutil.rmtree(p) if p.is_dir() else p.unlink()
    missing = [f for f in REQUIRED_FILES if not (target / f).is_file()]
    if missing:
        raise RuntimeError(f"backbone writer did not produce {missing} in {target}")


def build_backbone_dir(path: str | Path, arch: str = "tiny", force: bool = False) -> Path:
    """Write (idempotently) an offline SmolVLM directory of architecture `arch` at `path`; return it."""
    path = Path(path).expanduser()
    spec = arch_spec(arch)
    if not force and _is_complete(path, spec):
        return path
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    try:
        _write(tmp, spec)
        if path.exists():
            if not force and _is_complete(path, spec):  # another process won the race
                return path
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old.", dir=path.parent))
            os.replace(path, old / "d")
            shutil.rmtree(old, ignore_errors=True)
        try:
            os.replace(tmp, path)
        except OSError:
            if not _is_complete(path, spec):
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def build_tiny_backbone(path: str | Path | None = None, force: bool = False) -> Path:
    """Write the tiny random SmolVLM directory (default `default_tiny_dir()`) if needed; return its path."""
    return build_backbone_dir(default_tiny_dir() if path is None else path, "tiny", force=force)


def build_paper_arch_backbone(path: str | Path | None = None, force: bool = False) -> Path:
    """Write the SmolVLM2-500M architecture directory (stand-in tokenizer, no weights) if needed."""
    return build_backbone_dir(default_paper_arch_dir() if path is None else path, "smolvlm2_500m", force=force)
