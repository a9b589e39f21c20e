"""`smva params`: the paper's parameter counts, from the architecture alone (meta device, offline)."""

import json

import pytest
from typer.testing import CliRunner

from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError


@pytest.fixture(autouse=True)
def _cache(tmp_path_factory, monkeypatch):
    monkeypatch.setenv("SMVA_CACHE", str(tmp_path_factory.getbasetemp() / "smva-cache"))


def test_paper_counts_json():
    res = CliRunner().invoke(app, ["params", "--preset", "paper", "--json", "--no-flops"])  # FLOPs: test_flops
    assert res.exit_code == 0, res.output
    counts = json.loads(res.stdout)
    assert (counts["B0"]["trainable"], counts["B0"]["total"]) == (99_880_992, 450_046_176)
    assert counts["M1"]["trainable"] == 76_293_792
    assert counts["M1"]["total"] == 450_046_176 - (99_880_992 - 76_293_792)
    # The table's rows: every component with its layers, summing to the totals.
    b0, m1 = counts["B0"]["components"], counts["M1"]["components"]
    assert b0["self_attn"] == {"trainable": 8 * 6_268_320, "total": 8 * 6_268_320, "layers": 8}
    assert m1["mamba"] == {"trainable": 8 * 3_319_920, "total": 8 * 3_319_920, "layers": 8}
    assert b0["vlm"]["trainable"] == 0 and b0["vlm"]["total"] == m1["vlm"]["total"]
    for model in counts.values():
        for key in ("trainable", "total"):
            assert sum(c[key] for c in model["components"].values()) == model[key]


def test_paper_components():
    from smolmamba_cli.experts.params import expert_counts

    c = expert_counts("paper")
    b0, m1 = c["B0"]["components"], c["M1"]["components"]
    assert b0["self_attn"]["total"] == 8 * 6_268_320 and b0["self_attn"]["layers"] == 8
    assert m1["mamba"]["total"] == 8 * 3_319_920 and m1["mamba"]["layers"] == 8
    assert b0["cross_attn"]["total"] == m1["cross_attn"]["total"] == 8 * 6_012_320
    assert b0["vlm"]["trainable"] == 0 and b0["vlm"]["total"] == m1["vlm"]["total"]


def test_table_and_errors():
    runner = CliRunner()
    res = runner.invoke(app, ["params", "--preset", "tiny"])
    assert res.exit_code == 0, res.output
    for word in ("B0", "M1", "trainable", "total", "mamba", "cross_attn"):
        assert word in res.stdout
    res = runner.invoke(app, ["params", "--preset", "huge"])
    assert res.exit_code != 0
    assert isinstance(res.exception, UserError)
    assert str(res.exception) == "unknown preset 'huge' (choose from paper, tiny)"
