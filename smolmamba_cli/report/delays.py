"""Success against the inference delay (analysis.delays) as tables (report.tables)."""

from __future__ import annotations

from ..analysis.delays import DelayAnalysis
from .tables import Column, Count, DiffOf, Horizon, Mean, PValue, Signed, Table, Text


def delay_tables(a: DelayAnalysis, level: float) -> list[Table]:
    """One row per (mode, d, N): each model's rate and, with a pair, the paired difference; then, with a
    pair, the drop from d = 0 to the largest delay per mode and N with its interaction."""
    pair = a.pair
    rows = []
    for mode, ds in a.cells.items():
        section = []
        for d, by_model in ds.items():
            horizons = sorted({h for hs in by_model.values() for h in hs})
            for h in horizons:
                if mode == "naive" and d == 0 and _sync_shows(a, h):
                    continue  # the same rollouts' rate as sync's row (naive at d = 0 is sync): shown once
                diff = a.paired.get(mode, {}).get(d, {}).get(h)
                section.append(
                    [
                        Text(mode),
                        Count(d),
                        Horizon(h),
                        *(None if h not in by_model.get(m, {}) else Mean(by_model[m][h].rate) for m in a.models),
                        *(
                            ()
                            if pair is None
                            else (None if diff is None else Signed(diff.diff, (diff.ci_low, diff.ci_high)),)
                        ),
                    ]
                )
        rows.append(section)
    columns = [Column(Text("execution"), numeric=False), Column(Text("d")), Column(Text("N"), numeric=False)]
    columns += [Column(Text(m)) for m in a.models]
    if pair is not None:
        columns.append(Column(DiffOf(pair[1], pair[0], level)))
    cells = Table(
        name="delays",
        title="Success rate (%) by inference delay",
        columns=columns,
        sections=rows,
        notes=[
            "d: the control steps between a call's observation and the first action of its chunk that runs.",
            "sync waits for every chunk, so it runs at d = 0 only; naive at d = 0 is sync, bit for bit: its rows "
            "are sync's (naive's drop starts from them).",
        ],
    )
    if not a.drops:
        return [cells]
    drop_rows = [
        [
            Text(mode),
            Horizon(h),
            Text(f"0→{dd.last}"),
            *(None if m not in dd.drop else Mean(dd.drop[m]) for m in a.models),
            *(() if pair is None else _interaction_cells(dd)),
        ]
        for mode, hs in a.drops.items()
        for h, dd in hs.items()
    ]
    columns = [
        Column(Text("execution"), numeric=False),
        Column(Text("N"), numeric=False),
        Column(Text("d"), numeric=False),
        *(Column(Text(f"{m} drop")) for m in a.models),
    ]
    notes = ["Each model's rate at d = 0 minus at the last delay, per seed over the tasks it ran at both."]
    if pair is not None:
        columns += [Column(DiffOf(pair[1], pair[0], level)), Column(Text("p"))]
        notes.append(
            f"{pair[1]}'s drop minus {pair[0]}'s over the tasks both ran at both delays (negative: {pair[1]} "
            "drops less); p: the sign-flip permutation test over tasks, as for the horizon interaction."
        )
    return [
        cells,
        Table(
            name="delay_drops", title="Drop over delays (points)", columns=columns, sections=[drop_rows], notes=notes
        ),
    ]


def _sync_shows(a: DelayAnalysis, h: int) -> bool:
    """Whether the table has a sync row at horizon h (sync runs at d = 0 only)."""
    return any(h in hs for hs in a.cells.get("sync", {}).get(0, {}).values())


def _interaction_cells(dd) -> tuple:
    it = dd.interaction
    return (None, None) if it is None else (Signed(it.diff, (it.ci_low, it.ci_high)), PValue(it.p))


__all__ = ["delay_tables"]
