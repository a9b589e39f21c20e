"""smolmamba_cli.report.terminal: the --json shape and the paper-style tables."""

from __future__ import annotations

import json

import pytest
from helpers.records import HAND_TABLE, PAIRED_JSON_KEYS, hand_records

from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize
from smolmamba_cli.report.formats import to_json
from smolmamba_cli.report.terminal import render_plain


@pytest.fixture(scope="module")
def summary():
    return summarize(hand_records(), InferenceSpec(resamples=2_000, seed=1), pair=("B0", "M1"))


def test_json_shape(summary):
    out = json.loads(json.dumps(to_json(summary)))  # plain JSON types only
    assert list(out) == PAIRED_JSON_KEYS
    assert set(out["suites"]["libero_spatial"]["M1"]) == {"1", "50"}  # horizon keys are strings
    assert set(out["overall"]["B0"]["1"]) == {"mean", "std", "seeds"}
    assert set(out["paired"]["1"]) == {"baseline", "candidate", "diff", "ci_low", "ci_high", "n_tasks", "resamples"}
    assert out["overall"]["M1"]["1"]["mean"] == 78.125  # unrounded


def test_json_without_pairing_has_no_paired_key():
    assert "paired" not in to_json(summarize(hand_records()))


def _cells(text: str, label: str) -> list[str]:
    """The stripped cells of the table row that starts with `label`."""
    line = next(line for line in text.splitlines() if line.startswith(f"│ {label} "))
    return [c.strip() for c in line.split("│")[1:-1]]


def test_plain_tables_are_laid_out_like_the_paper(summary):
    text = render_plain(summary)
    assert "Mean success rate (%) over 2 suites, 4 tasks" in text and "mean ± std over 2 seeds (ddof=0)" in text
    assert "M1−B0 [95% CI]" in text and "@N=50" in text
    assert _cells(text, "N=50") == ["N=50", "40.6 ± 3.1", "62.5 ± 0.0", "+21.9 [+15.6, +25.0]"]
    assert _cells(text, "N=1→50 drop") == ["N=1→50 drop", "40.6", "15.6", "-25.0"]
    assert _cells(text, "Spatial") == ["Spatial", "81.2 ± 6.2", "81.2 ± 6.2", "43.8 ± 6.2", "62.5 ± 0.0", "+18.8"]
    assert _cells(text, "Average") == ["Average", "81.2", "78.1", "40.6", "62.5", "+21.9"]
    assert "\x1b[" not in text  # no colour codes


def test_any_number_of_models_and_missing_cells():
    table = dict(HAND_TABLE)
    table |= {("X2", 0, suite, task): {1: 1} for (_, _, suite, task) in HAND_TABLE}  # one seed, N=1 only
    summary = summarize(hand_records(table))
    assert summary.models == ["B0", "M1", "X2"] and "X2" not in summary.drop
    text = render_plain(summary)
    assert "25.0 ± 0.0" in text and "—" in text  # X2 at N=50 is missing
