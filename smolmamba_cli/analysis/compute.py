"""What a success rate costs: per model and execution horizon N, the policy calls and FLOPs of a control step and
of an episode, the latency of a call, and whether this device could run it in real time (`smva stats --compute`).

Cost: GFLOPs per control step (calls x FLOPs per call / steps) is what running the policy costs the robot, and
the frontier's axis. Per episode mixes in success: an episode that succeeds stops early and makes fewer calls,
so of two models with equal cost per call the more successful one reads cheaper per episode.

Latency depends on the processes that computed the calls (results.records.LAYOUTS), their torch threads and
their batches, none of which changes an outcome: so outcomes and FLOPs pool over layouts, as the protocol
allows, and latencies are given per layout, never pooled across them. They are quantiles over every warm call
of the cell's rollouts in that layout (each rollout's `call_ms`; the policy's untimed first call of a kind is
`cold_ms`, apart). A call's latency sets the smallest inference delay this device imposes: the robot acts every
control period dt (its benchmark's, benchmarks.control_dt: LIBERO 1/20 s, Meta-World 1/80 s), so a chunk
observed at step s is ready min_delay_steps = ceil(latency / dt) steps later (unknown for rows without a period,
a robot's, or with several). That delay is taken at the DELAY_QUANTILE of the calls, not at their median: real
time means that nearly every chunk is in time, not half of them. At horizon N the next chunk is wanted N steps
after its observation at the latest (the lockstep timing of issue 21: d <= N), and its actions d..d+N-1 must
exist (d + N <= the chunk size), so a layout keeps up in real time when min_delay_steps <= N and
min_delay_steps + N <= the chunk size; "unknown" (None) when the run records no chunk size. Like every other
table, crashed rollouts (error set) are not outcomes and are left out, and the rate is the mean over seeds of
each seed's mean task rate, in %.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..benchmarks import CONTROL_DT as CONTROL_PERIODS
from ..benchmarks import control_dt
from ..results.records import RolloutRecord
from .stats import seed_cells, task_rates

CONTROL_DT = CONTROL_PERIODS["libero"]  # seconds: LIBERO's control period, min_delay_steps' default
DELAY_QUANTILE = 90  # percentile of a layout's warm calls that min_delay_steps is taken at
# The per-rollout columns this analysis reads; rows stored before they were measured have none of them
# (0008: FLOPs and policy time; 0010: the calls' latencies and the layout that computed them).
MEASURED = ("policy_seconds", "flops_per_call", "call_ms", "engine", "torch_threads")
UNRECORDED = "unrecorded"  # the layout of a rollout stored before layouts were recorded


@dataclass(frozen=True)
class LatencyCell:
    """One model at one N in one layout: quantiles over every warm call of its rollouts there (ms)."""

    rollouts: int
    calls: int  # warm calls timed
    rows_per_call: float | None  # mean rows of the batches the calls were in (policy_batch)
    cold_ms: float | None  # median of the cold first calls recorded (None: none in these rollouts)
    p50_ms: float | None
    p90_ms: float | None
    p99_ms: float | None
    control_dt_s: float | None  # the rollouts' control period (benchmarks.control_dt); None: unknown or several
    min_delay_steps: int | None  # ceil(the DELAY_QUANTILE call / control_dt_s)
    realtime: bool | None  # None: unknown (no latency, or no chunk size recorded)


@dataclass(frozen=True)
class ComputeCell:
    """One model at one N over its selected rollouts: outcomes and FLOPs pooled, latency per layout. Each
    measured field is over the rollouts that have it (None when none has)."""

    rate: float  # %: the mean over seeds of each seed's mean task rate, as in smva stats
    n: int  # rollouts with an outcome
    calls_per_episode: float | None
    gflops_per_call: float | None
    gflops_per_step: float | None  # sum of calls x FLOPs / sum of control steps: success does not lower it
    gflops_per_episode: float | None  # mixes cost and success: successful episodes stop early
    policy_s_per_episode: float | None
    latency: dict[str, LatencyCell]  # layout_label -> its latency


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


def realtime(delay_steps: int, horizon: int, chunk_size: int | None) -> bool | None:
    """Whether a policy whose chunks arrive `delay_steps` after their observation keeps up at horizon N: the
    delay fits in N, and the actions it leaves (delay..delay+N-1) fit in the chunk; None (unknown) without a
    chunk size, since N alone cannot say it."""
    if chunk_size is None:
        return None
    return delay_steps <= horizon and delay_steps + horizon <= chunk_size


def layout_label(record: RolloutRecord) -> str:
    """The processes that computed a rollout's calls, as the table shows them: 'ray, 1 thread'."""
    if record.engine is None:
        return UNRECORDED
    threads = record.torch_threads
    return f"{record.engine}, {threads} thread{'' if threads == 1 else 's'}"


def run_chunk_sizes(runs) -> dict[str, int]:
    """Model label -> its chunk size, from its runs (results.records.RunRecord): the chunk size a sweep stored
    from the checkpoint, else the policy config a training run recorded; a label whose runs record none, or
    several, is left out."""
    sizes: dict[str, set] = {}
    for run in runs:
        size = run.chunk_size or ((run.config or {}).get("policy") or {}).get("chunk_size")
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
    (a model without one is "unknown"). Error rows are left out."""
    outcomes = [r for r in records if r.error is None]
    order = list(models) if models else list(dict.fromkeys(r.model for r in outcomes))
    by_cell: dict[tuple[str, int], list[RolloutRecord]] = {}
    for r in outcomes:
        by_cell.setdefault((r.model, r.horizon), []).append(r)
    cells: dict[str, dict[int, ComputeCell]] = {m: {} for m in order}
    for (model, horizon), rows in sorted(by_cell.items(), key=lambda kv: (order.index(kv[0][0]), kv[0][1])):
        cells[model][horizon] = _cell(rows, horizon, (chunk_sizes or {}).get(model))
    warnings = []
    lacking = sum(1 for r in outcomes if any(getattr(r, f) is None for f in MEASURED))
    if lacking:
        warnings.append(
            f"{lacking} of {len(outcomes)} rollouts lack compute measurements ({', '.join(MEASURED)}: recorded "
            "before they were measured, or by a runner that does not): their cells' fields are null or over the rest"
        )
    unknown = sorted({m for m, hs in cells.items() if hs and (chunk_sizes or {}).get(m) is None})
    if unknown:
        warnings.append(
            f"no chunk size recorded for {', '.join(unknown)}: real-time is unknown there (a sweep stores it "
            "with the run from the checkpoint)"
        )
    return Compute(order, cells, warnings)


def _mean(values: list[float]) -> float | None:
    return statistics.fmean(values) if values else None


def _have(rows: list[RolloutRecord], field: str) -> list:
    return [getattr(r, field) for r in rows if getattr(r, field) is not None]


def _cell(rows: list[RolloutRecord], horizon: int, chunk_size: int | None) -> ComputeCell:
    costed = [r for r in rows if r.flops_per_call is not None and r.policy_calls is not None and r.steps]
    flops = _mean(_have(rows, "flops_per_call"))
    per_step = sum(r.flops_per_call * r.policy_calls for r in costed) / sum(r.steps for r in costed) if costed else None
    per_episode = _mean([r.flops_per_call * r.policy_calls for r in costed])
    by_layout: dict[str, list[RolloutRecord]] = {}
    for r in rows:
        by_layout.setdefault(layout_label(r), []).append(r)
    return ComputeCell(
        rate=seed_cells(task_rates(rows), lambda r: ())[()].mean,
        n=len(rows),
        calls_per_episode=_mean(_have(rows, "policy_calls")),
        gflops_per_call=None if flops is None else flops / 1e9,
        gflops_per_step=None if per_step is None else per_step / 1e9,
        gflops_per_episode=None if per_episode is None else per_episode / 1e9,
        policy_s_per_episode=_mean(_have(rows, "policy_seconds")),
        latency={label: _latency(group, horizon, chunk_size) for label, group in sorted(by_layout.items())},
    )


def _latency(rows: list[RolloutRecord], horizon: int, chunk_size: int | None) -> LatencyCell:
    calls = np.array([ms for r in rows for ms in (r.call_ms or [])], dtype=float)
    q = (lambda p: float(np.percentile(calls, p))) if calls.size else (lambda p: None)
    at = q(DELAY_QUANTILE)
    periods = {control_dt(r.suite) for r in rows}
    dt = periods.pop() if len(periods) == 1 else None
    steps = None if at is None or dt is None else min_delay_steps(at, dt)
    colds = _have(rows, "cold_ms")
    return LatencyCell(
        rollouts=len(rows),
        calls=int(calls.size),
        rows_per_call=_mean(_have(rows, "policy_batch")),
        cold_ms=statistics.median(colds) if colds else None,
        p50_ms=q(50),
        p90_ms=q(90),
        p99_ms=q(99),
        control_dt_s=dt,
        min_delay_steps=steps,
        realtime=None if steps is None else realtime(steps, horizon, chunk_size),
    )


CELL_FIELDS = (
    "rate",
    "n",
    "calls_per_episode",
    "gflops_per_call",
    "gflops_per_step",
    "gflops_per_episode",
    "policy_s_per_episode",
)
LATENCY_FIELDS = (
    "rollouts",
    "calls",
    "rows_per_call",
    "cold_ms",
    "p50_ms",
    "p90_ms",
    "p99_ms",
    "control_dt_s",
    "min_delay_steps",
    "realtime",
)


def compute_json(c: Compute) -> dict:
    """{"compute": {model: {"N": {rate, n, calls_per_episode, gflops_per_call, gflops_per_step,
    gflops_per_episode, policy_s_per_episode, "latency": {layout: {rollouts, calls, rows_per_call, cold_ms,
    p50_ms, p90_ms, p99_ms, control_dt_s, min_delay_steps, realtime (null: unknown)}}}}}, "delay_quantile",
    "warnings"}."""

    def cell(cell: ComputeCell) -> dict:
        latency = {k: {f: getattr(v, f) for f in LATENCY_FIELDS} for k, v in cell.latency.items()}
        return {f: getattr(cell, f) for f in CELL_FIELDS} | {"latency": latency}

    return {
        "compute": {m: {str(h): cell(v) for h, v in hs.items()} for m, hs in c.cells.items()},
        "delay_quantile": DELAY_QUANTILE,
        "warnings": c.warnings,
    }


def pareto(points: Sequence[tuple[float, float]]) -> list[bool]:
    """For (cost, success) points: True where no other point costs no more and succeeds no less, being
    strictly better in one (the accuracy-complexity frontier)."""
    return [
        not any(c2 <= c and s2 >= s and (c2 < c or s2 > s) for j, (c2, s2) in enumerate(points) if j != i)
        for i, (c, s) in enumerate(points)
    ]
