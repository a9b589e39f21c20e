"""What a success rate costs: per model and execution horizon N, the policy calls, FLOPs and seconds of an
episode, the latency of a call, and whether this device could run it in real time (`smva stats --compute`).

A call's latency sets the smallest inference delay this device imposes: the robot acts every CONTROL_DT
seconds, so a chunk observed at step s is ready min_delay_steps = ceil(latency / CONTROL_DT) steps later.
At horizon N the next chunk is wanted N steps after its observation at the latest (the lockstep timing of
issue 21: d <= N), and its actions d..d+N-1 must exist (d + N <= the chunk size), so the row is real-time
feasible when min_delay_steps <= N and min_delay_steps + N <= chunk size (where the run records its chunk
size). Like every other table, crashed rollouts (error set) are not outcomes and are left out, and the rate is
the mean over seeds of each seed's mean task rate, in %.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

from ..results.records import RolloutRecord
from .stats import seed_cells, task_rates

CONTROL_DT = 1 / 20  # seconds: LIBERO's control period (its simulator steps at 20 Hz)
# The per-rollout columns this analysis reads (migration 0008); older rows have none of them.
MEASURED = ("policy_seconds", "latency_ms_p50", "latency_ms_p90", "flops_per_call")


@dataclass(frozen=True)
class ComputeCell:
    """One model at one N over its selected rollouts. Each measured field is over the rollouts that have it
    (None when none has): means per episode; the latencies are the median over rollouts of each rollout's
    own median and p90 call latency."""

    rate: float  # %: the mean over seeds of each seed's mean task rate, as in smva stats
    n: int  # rollouts with an outcome
    calls_per_episode: float | None
    gflops_per_call: float | None
    gflops_per_episode: float | None
    policy_s_per_episode: float | None
    latency_ms_p50: float | None
    latency_ms_p90: float | None
    min_delay_steps: int | None
    realtime: bool | None


@dataclass(frozen=True)
class Compute:
    models: list[str]
    cells: dict[str, dict[int, ComputeCell]]  # model -> N -> cell
    warnings: list[str]


def min_delay_steps(latency_ms: float, dt: float = CONTROL_DT) -> int:
    """The whole control steps a call of `latency_ms` takes: ceil(latency / dt) (0 for an instant call)."""
    if latency_ms < 0:
        raise ValueError(f"latency must be >= 0, got {latency_ms}")
    return math.ceil(latency_ms / (1000 * dt))


def realtime(delay_steps: int, horizon: int, chunk_size: int | None = None) -> bool:
    """Whether a policy whose chunks arrive `delay_steps` after their observation keeps up at horizon N: the
    delay fits in N, and the actions it leaves (delay..delay+N-1) fit in the chunk (None: not checked)."""
    return delay_steps <= horizon and (chunk_size is None or delay_steps + horizon <= chunk_size)


def run_chunk_sizes(runs) -> dict[str, int]:
    """Model label -> its chunk size, from the policy config its runs (results.records.RunRecord) recorded in
    training; a label whose runs record none, or several, is left out."""
    sizes: dict[str, set] = {}
    for run in runs:
        size = ((run.config or {}).get("policy") or {}).get("chunk_size")
        if size is not None:
            sizes.setdefault(run.label, set()).add(int(size))
    return {label: next(iter(s)) for label, s in sizes.items() if len(s) == 1}


def compute_cells(
    records: Sequence[RolloutRecord],
    models: Sequence[str] | None = None,
    chunk_sizes: dict[str, int] | None = None,
) -> Compute:
    """The ComputeCell of every (model, N) in `records` (one delay and execution slice: callers select it);
    `models` gives the order (default: first seen); `chunk_sizes` model -> its chunk size, for `realtime`
    (a model without one is checked against N alone). Error rows are left out."""
    outcomes = [r for r in records if r.error is None]
    order = list(models) if models else list(dict.fromkeys(r.model for r in outcomes))
    by_cell: dict[tuple[str, int], list[RolloutRecord]] = {}
    for r in outcomes:
        by_cell.setdefault((r.model, r.horizon), []).append(r)
    cells: dict[str, dict[int, ComputeCell]] = {m: {} for m in order}
    for (model, horizon), rows in sorted(by_cell.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1])):
        cells[model][horizon] = _cell(rows, horizon, (chunk_sizes or {}).get(model))
    lacking = sum(1 for r in outcomes if any(getattr(r, f) is None for f in MEASURED))
    warnings = []
    if lacking:
        warnings.append(
            f"{lacking} of {len(outcomes)} rollouts lack compute measurements ({', '.join(MEASURED)}: recorded "
            "before they were measured, or by a runner that does not): their cells' fields are null or over the rest"
        )
    return Compute(order, cells, warnings)


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def _cell(rows: list[RolloutRecord], horizon: int, chunk_size: int | None) -> ComputeCell:
    def have(field: str) -> list:
        return [getattr(r, field) for r in rows if getattr(r, field) is not None]

    per_episode = [r.flops_per_call * r.policy_calls for r in rows if r.flops_per_call is not None and r.policy_calls]
    p50s, p90s = have("latency_ms_p50"), have("latency_ms_p90")
    p50 = statistics.median(p50s) if p50s else None
    steps = None if p50 is None else min_delay_steps(p50)
    flops = _mean(have("flops_per_call"))
    episode = _mean(per_episode)
    return ComputeCell(
        rate=seed_cells(task_rates(rows), lambda r: ())[()].mean,
        n=len(rows),
        calls_per_episode=_mean(have("policy_calls")),
        gflops_per_call=None if flops is None else flops / 1e9,
        gflops_per_episode=None if episode is None else episode / 1e9,
        policy_s_per_episode=_mean(have("policy_seconds")),
        latency_ms_p50=p50,
        latency_ms_p90=statistics.median(p90s) if p90s else None,
        min_delay_steps=steps,
        realtime=None if steps is None else realtime(steps, horizon, chunk_size),
    )


def compute_json(c: Compute) -> dict:
    """{"compute": {model: {"N": {rate, calls_per_episode, gflops_per_call, gflops_per_episode,
    policy_s_per_episode, latency_ms_p50, latency_ms_p90, min_delay_steps, realtime, n}}}, "control_dt_s",
    "warnings"}."""
    fields = (
        "rate",
        "calls_per_episode",
        "gflops_per_call",
        "gflops_per_episode",
        "policy_s_per_episode",
        "latency_ms_p50",
        "latency_ms_p90",
        "min_delay_steps",
        "realtime",
        "n",
    )
    return {
        "compute": {
            m: {str(h): {f: getattr(cell, f) for f in fields} for h, cell in hs.items()} for m, hs in c.cells.items()
        },
        "control_dt_s": CONTROL_DT,
        "warnings": c.warnings,
    }


def pareto(points: Sequence[tuple[float, float]]) -> list[bool]:
    """For (cost, success) points: True where no other point costs no more and succeeds no less, being
    strictly better in one (the accuracy-complexity frontier)."""
    return [
        not any(c2 <= c and s2 >= s and (c2 < c or s2 > s) for j, (c2, s2) in enumerate(points) if j != i)
        for i, (c, s) in enumerate(points)
    ]
