"""The offline SmolVLM directories: exactly what lerobot's SmolVLA needs, written once."""

import json

import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.experts.tiny_backbone import (
    REQUIRED_FILES,
    arch_spec,
    build_backbone_dir,
    build_paper_arch_backbone,
    build_tiny_backbone,
    default_tiny_dir,
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return build_tiny_backbone(tmp_path_factory.mktemp("bb") / "tiny")


def test_exact_files_and_idempotent(tiny):
    assert sorted(p.name for p in tiny.iterdir()) == sorted(REQUIRED_FILES)
    mtimes = {p.name: p.stat().st_mtime_ns for p in tiny.iterdir()}
    assert build_tiny_backbone(tiny) == tiny
    assert {p.name: p.stat().st_mtime_ns for p in tiny.iterdir()} == mtimes
    assert not [p for p in tiny.parent.iterdir() if p.name.startswith(".")]  # no temp dirs left


def test_incomplete_dir_is_rebuilt(tmp_path):
    d = build_tiny_backbone(tmp_path / "t")
    (d / "tokenizer.json").unlink()
    build_tiny_backbone(d)
    assert sorted(p.name for p in d.iterdir()) == sorted(REQUIRED_FILES)


def test_tiny_config_and_tokenizer(tiny):
    from transformers import AutoConfig, AutoTokenizer

    cfg = AutoConfig.from_pretrained(tiny)
    assert cfg.model_type == "smolvlm" and cfg.scale_factor == 2
    t, v = cfg.text_config, cfg.vision_config
    assert (t.hidden_size, t.num_hidden_layers, t.num_attention_heads, t.num_key_value_heads, t.head_dim) == (
        64,
        4,
        4,
        2,
        16,
    )
    assert (v.hidden_size, v.num_hidden_layers, v.image_size, v.patch_size) == (32, 2, 64, 8)
    tok = AutoTokenizer.from_pretrained(tiny)
    assert cfg.image_token_id == tok.convert_tokens_to_ids("<image>")
    for name in ("fake_image_token_id", "global_image_token_id", "pad_token_id", "bos_token_id", "eos_token_id"):
        assert isinstance(getattr(tok, name), int)
    ids = tok("pick up the black bowl and place it on the plate\n")["input_ids"]
    assert tok.unk_token_id not in ids and max(ids) < t.vocab_size
    proc = json.loads((tiny / "processor_config.json").read_text())
    assert proc["image_seq_len"] == 16 and proc["image_processor"]["do_image_splitting"] is False


def test_lerobot_accepts_it(tiny):
    from lerobot.policies.smolvla.smolvlm_with_expert import SmolVLMWithExpertModel

    m = SmolVLMWithExpertModel(
        model_id=str(tiny),
        load_vlm_weights=False,
        attention_mode="cross_attn",
        self_attn_every_n_layers=2,
        expert_width_multiplier=0.75,
    )
    assert m.expert_hidden_size == 48 and len(m.lm_expert.layers) == 4
    assert isinstance(m.processor.tokenizer.fake_image_token_id, int)


def test_paper_arch_dir(tmp_path):
    from transformers import AutoConfig

    d = build_paper_arch_backbone(tmp_path / "p")
    assert sorted(p.name for p in d.iterdir()) == sorted(REQUIRED_FILES)
    cfg = AutoConfig.from_pretrained(d)
    t, v = cfg.text_config, cfg.vision_config
    assert (
        t.hidden_size,
        t.intermediate_size,
        t.num_hidden_layers,
        t.num_attention_heads,
        t.num_key_value_heads,
        t.head_dim,
        t.vocab_size,
    ) == (960, 2560, 32, 15, 5, 64, 49280)
    assert t.rope_parameters["rope_theta"] == 100000
    assert (
        v.hidden_size,
        v.num_hidden_layers,
        v.num_attention_heads,
        v.intermediate_size,
        v.image_size,
        v.patch_size,
    ) == (768, 12, 12, 3072, 512, 16)
    assert (cfg.scale_factor, cfg.image_token_id) == (4, 49190)
    assert json.loads((d / "processor_config.json").read_text())["image_seq_len"] == 64


def test_default_dir_and_errors(monkeypatch, tmp_path):
    monkeypatch.setenv("SMVA_CACHE", str(tmp_path))
    assert default_tiny_dir() == tmp_path / "tiny-smolvlm2"
    with pytest.raises(UserError):
        arch_spec("nope")
    with pytest.raises(UserError):
        build_backbone_dir(tmp_path / "x", "nope")
