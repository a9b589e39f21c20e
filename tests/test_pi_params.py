"""`smva params --policy pi05`: the grid mask x mixer with its parameters and FLOPs, and the matched control."""

import json

import pytest
from typer.testing import CliRunner

from smolmamba_cli.cli import app

pytestmark = pytest.mark.slow


def test_the_pi05_grid_and_its_matched_control():
    result = CliRunner().invoke(app, ["params", "--policy", "pi05", "--preset", "tiny", "--json"])
    assert result.exit_code == 0, result.output
    rows = json.loads(result.output.strip().splitlines()[-1])
    cells, control = rows[:9], rows[-1]
    assert len(rows) == 10
    assert {(r["action_mask"], r["mixer"], r["direction"]) for r in cells} == {
        (m, x, d)
        for m in ("full", "causal", "none")
        for x, d in (("none", ""), ("mamba", "causal"), ("mamba", "bidirectional"))
    }
    assert cells[0]["label"] == "PI05" and cells[4]["label"] == "PI05-causal+M1"
    by = {(r["action_mask"], r["direction"]): r for r in cells}
    for mask in ("full", "causal", "none"):  # a mask changes no parameter and no FLOP count
        assert by[(mask, "")]["expert_params"] == cells[0]["expert_params"] and by[(mask, "")]["mixer_params"] == 0
        # a second scan, one norm: between one and two causal blocks
        causal = by[(mask, "causal")]["mixer_params"]
        assert causal < by[(mask, "bidirectional")]["mixer_params"] < 2 * causal
        assert by[(mask, "causal")]["flops"] == by[("full", "causal")]["flops"]
    none, m1, bi = cells[0]["flops"]["expert"], by[("full", "causal")]["flops"]["expert"], cells[2]["flops"]["expert"]
    assert none < m1 < bi and cells[0]["flops"]["prefix"] == cells[1]["flops"]["prefix"]
    # The control: the position-wise MLP, as close to the causal Mamba blocks' parameters as its widths go.
    mamba = by[("full", "causal")]["mixer_params"]
    assert control["mixer"] == "mlp" and control["action_mask"] == "full"
    assert abs(control["mixer_params"] - mamba) < 0.1 * mamba
    assert cells[0]["trainable"] + control["mixer_params"] == control["trainable"]
