"""Success against the inference delay d (issue 21), as pure functions over rollout records.

A rollout's cell is (execution mode, delay d, model, horizon N). Within one mode and N, the delay axis is
paired like the horizon axis: every call index draws the same noise at every delay (evaluation.noise), so
the drop from d = 0 to the largest delay and its difference between two models reuse the horizon
statistics (analysis.stats.drops and interaction) with the delay in the horizon's place.

`naive` at d = 0 is `sync` bit for bit (evaluation.rollout), and sync cells run only at d = 0: a naive
slice without its own d = 0 rows takes sync's as its d = 0. RTC at d = 0 still blends towards the previous
chunk, so an rtc slice has only its own.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable

from ..errors import UserError
from .spec import InferenceSpec
from .stats import DROP_METHOD, Interaction, PairedDiff, drops, interaction, paired_diffs, seed_cells, task_rates

DELAYED_MODES = ("naive", "rtc")  # the modes a delay changes


@dataclasses.dataclass(frozen=True)
class DelayCell:
    """One model at one (mode, d, N): the mean over seeds of each seed's mean task rate (%) and the
    outcomes it is over."""

    rate: float
    n: int


@dataclasses.dataclass(frozen=True)
class DelayDrop:
    """Within one mode and N: each model's drop from d = 0 to `last` (points), and with a pair the
    candidate's drop minus the baseline's (analysis.stats.Interaction over delays)."""

    last: int
    drop: dict[str, float]
    interaction: Interaction | None


@dataclasses.dataclass(frozen=True)
class DelayAnalysis:
    """cells mode -> d -> model -> N -> DelayCell; with a pair, paired mode -> d -> N -> PairedDiff; drops
    mode -> N -> DelayDrop (modes with at least two delays at that N); warnings."""

    models: list[str]
    cells: dict[str, dict[int, dict[str, dict[int, DelayCell]]]]
    paired: dict[str, dict[int, dict[int, PairedDiff]]]
    drops: dict[str, dict[int, DelayDrop]]
    pair: tuple[str, str] | None
    warnings: list[str]


def _cell(r) -> tuple:
    return (r.model, r.seed, r.suite, r.task_id, r.horizon)


def mode_slices(records: Iterable, modes: Iterable[str] | None = None) -> dict[str, list]:
    """Each execution mode's rollouts (outcomes only; `modes`: only these), naive's d = 0 taken from sync's in
    every (model, seed, task, N) cell that has no naive d = 0 of its own."""
    by_mode: dict[str, list] = {}
    for r in records:
        if r.error is None:
            by_mode.setdefault(r.execution, []).append(r)
    naive, sync = by_mode.get("naive"), by_mode.get("sync", [])
    if naive is not None:
        own = {_cell(r) for r in naive if r.delay == 0}
        taken = [dataclasses.replace(r, execution="naive") for r in sync if r.delay == 0 and _cell(r) not in own]
        by_mode["naive"] = taken + naive
    return {m: rows for m, rows in by_mode.items() if modes is None or m in modes}


def _as_horizon(records: list, horizon: int) -> list:
    """The rollouts at this N with the delay in the horizon's place (so drops/interaction run over delays)."""
    return [dataclasses.replace(r, horizon=r.delay) for r in records if r.horizon == horizon]


def analyse_delays(
    records: Iterable,
    spec: InferenceSpec = InferenceSpec(),
    *,
    pair: tuple[str, str] | None = None,
    modes: Iterable[str] | None = None,
) -> DelayAnalysis:
    """Rates per (mode, d, model, N); with `pair` (baseline, candidate), the paired difference per cell and,
    per mode and N, the interaction of the drop from d = 0 to the largest delay (the bootstrap and sign-flip
    test of `spec`, as for horizons).

    `modes`: only these execution modes (None: all); naive's d = 0 comes from sync rollouts among `records`
    even when sync is not one of them. The drop's last delay is the largest both models of `pair` ran (without
    a pair, the largest any model ran).

    Raises UserError when no rollout has an outcome, or a model of `pair` is absent."""
    by_mode = mode_slices(records, modes)
    if not by_mode:
        raise UserError("no rollout outcomes to summarise by delay")
    models = sorted({r.model for rows in by_mode.values() for r in rows})
    absent = [m for m in pair or () if m not in models]
    if absent:
        raise UserError(f"no rollouts of {', '.join(absent)} to compare (models: {', '.join(models)})")
    cells: dict = {}
    paired: dict = {}
    out_drops: dict = {}
    warnings: list[str] = []
    for mode in sorted(by_mode):
        rows = by_mode[mode]
        for d in sorted({r.delay for r in rows}):
            at_d = [r for r in rows if r.delay == d]
            rates = task_rates(at_d)
            counts: dict[tuple, int] = {}
            for r in at_d:
                counts[(r.model, r.horizon)] = counts.get((r.model, r.horizon), 0) + 1
            per_model: dict[str, dict[int, DelayCell]] = {}
            for (m, h), c in sorted(seed_cells(rates, lambda r: (r.model, r.horizon)).items()):
                per_model.setdefault(m, {})[h] = DelayCell(c.mean, counts[(m, h)])
            cells.setdefault(mode, {})[d] = per_model
            if pair is not None:
                try:
                    paired.setdefault(mode, {})[d] = paired_diffs(rates, *pair, spec)
                except UserError as exc:
                    warnings.append(f"{mode} d={d}: {exc}")
        if mode not in DELAYED_MODES:
            continue
        for h in sorted({r.horizon for r in rows}):
            ran = {m: {r.delay for r in rows if r.horizon == h and r.model == m} for m in models}
            delays = sorted(set.intersection(*(ran[m] for m in pair)) if pair else set.union(*ran.values()))
            if len(delays) < 2 or delays[0] != 0:
                if len(set.union(*ran.values())) > 1:
                    of = f" both {pair[0]} and {pair[1]} ran" if pair else ""
                    warnings.append(f"{mode} N={h}: no two delays{of} starting at d=0, so no drop over delays")
                continue
            last = delays[-1]
            rates = task_rates(_as_horizon(rows, h))
            drop, left_out = drops(rates, models, [0, last])
            for m, k in left_out.items():
                warnings.append(
                    f"{mode} N={h}: the drop d=0→{last} of {m} leaves out {k} (task, seed) cell(s) "
                    "that lack one of the two delays"
                )
            inter = None
            if pair is not None:
                try:
                    inter = interaction(rates, *pair, (0, last), spec)
                except UserError:  # its message names the delays as horizons: say it in delays
                    warnings.append(f"{mode} N={h}: {pair[0]} and {pair[1]} have no task run at both d=0 and d={last}")
            out_drops.setdefault(mode, {})[h] = DelayDrop(last, drop, inter)
    return DelayAnalysis(models, cells, paired, out_drops, pair, warnings)


def delay_json(analysis: DelayAnalysis, spec: InferenceSpec) -> dict:
    """`delay{mode:{"d":{model:{"N":{rate, n}}}}}`; with a pair `delay_paired{mode:{"d":{"N":{...}}}}` (stats'
    paired difference); `delay_drop{mode:{"N":{last, drop{model}, interaction}}}`, the interaction in the form
    of the horizon interaction's; and `methods`."""
    out: dict = {
        "delay": {
            mode: {
                str(d): {m: {str(h): dataclasses.asdict(c) for h, c in hs.items()} for m, hs in ms.items()}
                for d, ms in ds.items()
            }
            for mode, ds in analysis.cells.items()
        },
        "delay_drop": {
            mode: {
                str(h): {
                    "last": dd.last,
                    "drop": dd.drop,
                    "interaction": None if dd.interaction is None else dataclasses.asdict(dd.interaction),
                }
                for h, dd in hs.items()
            }
            for mode, hs in analysis.drops.items()
        },
        "methods": {
            "rate": "per cell: the mean over seeds of each seed's mean task rate (%); n: the outcomes",
            "drop": "per mode and N: " + DROP_METHOD.replace("horizon", "delay"),
            **dataclasses.asdict(spec),
        },
    }
    if analysis.pair is not None:
        out["delay_pair"] = {"baseline": analysis.pair[0], "candidate": analysis.pair[1]}
        out["delay_paired"] = {
            mode: {str(d): {str(h): dataclasses.asdict(p) for h, p in hs.items()} for d, hs in ds.items()}
            for mode, ds in analysis.paired.items()
        }
    return out


__all__ = ["DELAYED_MODES", "DelayAnalysis", "DelayCell", "DelayDrop", "analyse_delays", "delay_json", "mode_slices"]
