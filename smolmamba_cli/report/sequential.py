"""The sequential analysis (analysis.sequential) as tables (report.tables) and JSON."""

from __future__ import annotations

import dataclasses

from ..analysis.sequential import CLAIM_TEXT, PRIOR, SEED_PRIOR, Replay, Simulated
from .tables import Column, Count, Horizon, Mean, PValue, Table, Text

TEST_NAMES = {
    "paired": f"paired e-process on the discordant pairs (Beta({PRIOR:g}, {PRIOR:g}) mixture), Holm over the cells",
    "step": "STEP (Snyder et al. 2025, unpaired), Bonferroni over the cells",
}
ROUNDS = {
    "networks": "looked at after every round (round k: the k-th trial of every task and seed of both models)",
    "architecture": "looked at after every seed pair in seed order (round k: the k-th seed pair, won by whichever "
    "model won more of its discordant pairs over its trials)",
}


def _test_name(rep: Replay) -> str:
    if rep.claim == "architecture":
        prior = f"Beta({SEED_PRIOR:g}, {SEED_PRIOR:g})"
        return f"paired e-process on the seed pairs' wins ({prior} mixture), Holm over the cells"
    return TEST_NAMES[rep.test]


def claim_note(claim: str) -> str:
    """The sentence every output of a sequential decision carries: the claim it supports."""
    return f"Claim {claim}: a decision supports rejecting that {CLAIM_TEXT[claim]}."


def _cell_label(key: tuple) -> list:
    suite, horizon = key
    return ([Text(suite)] if suite is not None else []) + [Horizon(horizon)]


def _e(value: float | None) -> Text | None:
    return None if value is None else Text(f"{value:.3g}")


def sequential_tables(rep: Replay) -> list[Table]:
    """The decision per cell; for the paired test also the anytime p after each round."""
    label_columns = ([Column(Text("Suite"), numeric=False)] if rep.by_suite else []) + [
        Column(Text("N"), numeric=False)
    ]
    rows = [
        [
            *_cell_label(k),
            Text(r.decision),
            Text("—" if r.round is None else f"{r.round} of {r.rounds}"),
            Text(f"{r.rollouts_used} / {r.rollouts_total}"),
            _e(r.e_value),
            None if r.p_anytime is None else PValue(r.p_anytime),
            None if r.p_holm is None else PValue(r.p_holm),
        ]
        for k, r in rep.cells.items()
    ]
    notes = [
        f"{rep.candidate} vs {rep.baseline} at alpha {rep.alpha:g}, {ROUNDS[rep.claim]}: {_test_name(rep)}.",
        claim_note(rep.claim),
        "A decided cell stops there, as a sequential sweep stops it; rollouts count both models'.",
        *rep.notes,
    ]
    decisions = Table(
        name="sequential",
        title="Anytime-valid sequential test",
        columns=label_columns
        + [
            Column(Text("decision"), numeric=False),
            Column(Text("round")),
            Column(Text("rollouts used")),
            Column(Text("e-value")),
            Column(Text("p anytime")),
            Column(Text("p Holm")),
        ],
        sections=[rows],
        notes=notes,
    )
    if rep.test != "paired":
        return [decisions]
    rounds = max(r.rounds for r in rep.cells.values())
    path_rows = [
        [*_cell_label(k), *(PValue(v.p_anytime) for v in r.path), *([None] * (rounds - len(r.path)))]
        for k, r in rep.cells.items()
    ]
    path = Table(
        name="sequential_path",
        title="Anytime p after each round",
        columns=label_columns + [Column(Count(j + 1)) for j in range(rounds)],
        sections=[path_rows],
        notes=["1 / the running maximum of the e-value; — after the round a cell was decided."],
    )
    return [decisions, path]


def sequential_json(rep: Replay) -> dict:
    """`smva stats --sequential --json`: sequential{N: ...}, or sequential_by_suite{suite: {N: ...}}."""
    methods = {
        "test": _test_name(rep),
        "alpha": rep.alpha,
        "rounds": rep.trials,
        "claim": claim_note(rep.claim),
        "notes": rep.notes,
    }
    out: dict = {
        "baseline": rep.baseline,
        "candidate": rep.candidate,
        "test": rep.test,
        "alpha": rep.alpha,
        "claim": rep.claim,
    }
    cells = {k: dataclasses.asdict(r) for k, r in rep.cells.items()}
    if rep.by_suite:
        nested: dict = {}
        for (suite, horizon), cell in cells.items():
            nested.setdefault(suite, {})[str(horizon)] = cell
        out["sequential_by_suite"] = nested
    else:
        out["sequential"] = {str(h): cell for (_, h), cell in cells.items()}
    out["methods"] = methods
    return out


def simulated_table(sim: Simulated, contrast: str, design: tuple[int, int, int], alpha: float) -> Table:
    """`smva power --sequential`: the paired sequential test beside fixed-sample McNemar, one budget, both
    with Holm over the sweep's cells."""
    tasks, seeds, trials = design
    rows = [
        [
            Text("sequential (paired)"),
            Mean(100 * sim.power),
            Mean(sim.rollouts_expected),
            Count(sim.rollouts_budget),
        ],
        [Text("fixed McNemar, whole budget"), Mean(100 * sim.mcnemar_power), Count(sim.rollouts_budget), None],
        [
            Text("fixed McNemar, equal power"),
            None if sim.equal_power_rounds is None else Mean(100 * sim.power),
            None if sim.equal_power_rollouts is None else Count(sim.equal_power_rollouts),
            None,
        ],
    ]
    saved_share = None if sim.equal_power_rollouts is None else 1 - sim.rollouts_expected / sim.equal_power_rollouts
    saved = (
        "no fixed design within the budget reaches the sequential power"
        if sim.equal_power_rollouts is None
        else f"fixed McNemar reaches that power with {sim.equal_power_rounds} trials per task and seed, "
        f"{sim.equal_power_rollouts} rollouts: the sequential test expects {abs(saved_share):.0%} "
        f"{'fewer' if saved_share >= 0 else 'more'}"
    )
    return Table(
        name="sequential_power",
        title=f"Sequential design for {contrast}: {tasks} tasks x {seeds} seeds x up to {trials} trials",
        columns=[
            Column(Text("design"), numeric=False),
            Column(Text("power (%)")),
            Column(Text("rollouts")),
            Column(Text("budget")),
        ],
        sections=[rows],
        notes=[
            f"{sim.sweeps} simulated sweeps at alpha {alpha:g}, looked at after every round, of a Holm family of "
            f"{sim.cells} cell(s) (the sweep's horizons, or suites x horizons): this effect in one, none in the "
            f"{sim.cells - 1} other(s); both tests adjust over the family.",
            "Rollouts: both models' in the effect's cell, expected until its decision (the budget when undecided); "
            f"the whole sweep expects {sim.sweep_rollouts_expected:,.0f} of {sim.cells * sim.rollouts_budget:,}.",
            f"Power: decided for the side of the effect; for the other side in {100 * sim.wrong:.1f}%; a null "
            f"cell decided in {100 * sim.family_error:.1f}%.",
            claim_note("networks"),
            saved[0].upper() + saved[1:] + ".",
        ],
    )


def simulated_json(sim: Simulated) -> dict:
    return dataclasses.asdict(sim) | {"claim": "networks"}
