"""Success-rate statistics of the paper's Tables 1 and 2, as pure functions over rollout records.

Rates are percentages (0-100). A seed's value over a set of tasks is the mean of its per-task rates
(each the mean over trials); a cell reports the mean and the population std (ddof=0, as the paper
does) of those values over seeds. Crashed rollouts (error set) are not outcomes and are left out.
"""

from __future__ import annotations

from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from ..errors import UserError
from ..results.schema import SUITES

Task = tuple[str, int]  # (suite, task_id): the unit the paired comparison resamples
MAX_EXAMPLES = 5


@dataclass(frozen=True)
class TaskRate:
    """Success of one model seed on one task at one horizon."""

    model: str
    seed: int
    suite: str
    task_id: int
    horizon: int
    successes: int
    trials: int

    @property
    def rate(self) -> float:
        return 100.0 * self.successes / self.trials

    @property
    def task(self) -> Task:
        return (self.suite, self.task_id)


@dataclass(frozen=True)
class CellStats:
    """One table cell: each seed's mean task rate, summarised over seeds."""

    per_seed: dict[int, float]

    @property
    def mean(self) -> float:
        return float(np.mean(list(self.per_seed.values())))

    @property
    def std(self) -> float:
        return float(np.std(list(self.per_seed.values()), ddof=0))

    @property
    def seeds(self) -> int:
        return len(self.per_seed)


@dataclass(frozen=True)
class PairedDiff:
    """Candidate minus baseline at one horizon, over the tasks both have (each averaged over seeds)."""

    baseline: float
    candidate: float
    diff: float
    ci_low: float
    ci_high: float
    n_tasks: int
    resamples: int


@dataclass(frozen=True)
class Summary:
    models: list[str]
    horizons: list[int]
    suites: dict[str, dict[str, dict[int, CellStats]]]  # suite -> model -> horizon
    overall: dict[str, dict[int, CellStats]]  # model -> horizon, over every selected task
    drop: dict[str, float]  # model -> mean at its smallest horizon minus at its largest
    rates: list[TaskRate]
    warnings: list[str]
    pair: tuple[str, str] | None = None  # (baseline, candidate) when a paired comparison was asked
    paired: dict[int, PairedDiff] | None = None
    level: float = 0.95  # of the paired CIs


def task_rates(records: Iterable) -> list[TaskRate]:
    """The per (model, seed, suite, task, horizon) rate table; error rows are skipped."""
    counts: dict[tuple, list[int]] = {}
    for r in records:
        if r.error is not None:
            continue
        c = counts.setdefault((r.model, r.seed, r.suite, r.task_id, r.horizon), [0, 0])
        c[0] += bool(r.success)
        c[1] += 1
    return [TaskRate(*key, successes, trials) for key, (successes, trials) in sorted(counts.items())]


def seed_cells(rates: Iterable[TaskRate], key: Callable[[TaskRate], tuple]) -> dict[tuple, CellStats]:
    """Group rates by `key`; within a group each seed's value is the mean over its tasks."""
    groups: dict[tuple, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rates:
        groups[key(r)][r.seed].append(r.rate)
    return {k: CellStats({s: float(np.mean(v)) for s, v in sorted(seeds.items())}) for k, seeds in groups.items()}


def task_means(rates: Iterable[TaskRate]) -> dict[tuple[str, int], dict[Task, float]]:
    """(model, horizon) -> task -> rate averaged over the seeds that ran it."""
    groups: dict[tuple, dict[Task, list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in rates:
        groups[(r.model, r.horizon)][r.task].append(r.rate)
    return {k: {t: float(np.mean(v)) for t, v in sorted(tasks.items())} for k, tasks in groups.items()}


def drops(overall: dict[str, dict[int, CellStats]]) -> dict[str, float]:
    """Mean at the smallest horizon minus at the largest, for models with at least two horizons."""
    return {m: cells[min(cells)].mean - cells[max(cells)].mean for m, cells in overall.items() if len(cells) > 1}


def bootstrap_ci(values: np.ndarray, resamples: int, level: float,
                 rng: np.random.Generator) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean: all resamples drawn at once as an (R, n) index matrix."""
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    low, high = np.quantile(values[idx].mean(axis=1), [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


def paired_diffs(rates: list[TaskRate], baseline: str, candidate: str, *, resamples: int = 10_000,
                 level: float = 0.95, seed: int | None = None) -> dict[int, PairedDiff]:
    """Per horizon, candidate - baseline over the tasks both ran, with a bootstrap CI over tasks."""
    if resamples < 1:
        raise UserError(f"--resamples must be >= 1, got {resamples}")
    if not 0 < level < 1:
        raise UserError(f"--ci must be between 0 and 1 (exclusive), got {level}")
    means = task_means(rates)
    out: dict[int, PairedDiff] = {}
    for h in sorted({r.horizon for r in rates}):
        base, cand = means.get((baseline, h), {}), means.get((candidate, h), {})
        tasks = sorted(base.keys() & cand.keys())
        if not tasks:
            continue
        b = np.array([base[t] for t in tasks])
        c = np.array([cand[t] for t in tasks])
        # A fresh generator per horizon: a horizon's CI does not depend on which others were selected.
        low, high = bootstrap_ci(c - b, resamples, level, np.random.default_rng(seed))
        out[h] = PairedDiff(float(b.mean()), float(c.mean()), float((c - b).mean()), low, high, len(tasks), resamples)
    if not out:
        raise UserError(f"{baseline} and {candidate} have no task at a common horizon to compare")
    return out


def _listing(items: list[str]) -> str:
    shown = ", ".join(items[:MAX_EXAMPLES])
    return shown + (f" and {len(items) - MAX_EXAMPLES} more" if len(items) > MAX_EXAMPLES else "")


def _rate_name(r: TaskRate) -> str:
    return f"{r.model} seed {r.seed} {r.suite} task {r.task_id} N={r.horizon}"


def balance_warnings(records: list, rates: list[TaskRate]) -> list[str]:
    """Everything that makes the means less comparable than a full, balanced grid."""
    warnings = []
    errors = sum(r.error is not None for r in records)
    if errors:
        warnings.append(f"{errors} crashed rollout(s) (error set) left out of the rates")

    seeds_per_cell: dict[tuple, set[int]] = defaultdict(set)
    for r in rates:
        seeds_per_cell[(r.model, r.suite, r.horizon)].add(r.seed)
    counts = {cell: len(seeds) for cell, seeds in seeds_per_cell.items()}
    usual = Counter(counts.values()).most_common(1)[0][0] if counts else 0
    odd = [f"{m} {s} N={h} has {n}" for (m, s, h), n in sorted(counts.items()) if n != usual]
    if odd:
        warnings.append(f"cells have different numbers of seeds (most have {usual}): {_listing(odd)}")

    usual_trials = Counter(r.trials for r in rates).most_common(1)[0][0] if rates else 0
    odd = [f"{_rate_name(r)} has {r.trials}" for r in rates if r.trials != usual_trials]
    if odd:
        warnings.append(f"tasks have different trial counts (most have {usual_trials}): {_listing(odd)}")

    # Expected grid: every model's seeds x every selected horizon x every task seen in the data.
    tasks = sorted({r.task for r in rates})
    horizons = sorted({r.horizon for r in rates})
    present = {(r.model, r.seed, r.horizon, r.task) for r in rates}
    seeds_of = defaultdict(set)
    for r in rates:
        seeds_of[r.model].add(r.seed)
    missing = [f"{m} seed {s} N={h} {suite} task {t}" for m in sorted(seeds_of) for s in sorted(seeds_of[m])
               for h in horizons for suite, t in tasks if (m, s, h, (suite, t)) not in present]
    if missing:
        warnings.append(f"{len(missing)} (model, seed, horizon, task) combination(s) have no outcomes: "
                        f"{_listing(missing)}")
    return warnings


def suite_order(suites: Iterable[str]) -> list[str]:
    """LIBERO's order (Spatial, Object, Goal, Long) first, anything else after."""
    known = [s for s in SUITES if s in suites]
    return known + sorted(set(suites) - set(known))


def _nest(flat: dict[tuple, CellStats]) -> dict:
    """{(a, b, c): cell} -> {a: {b: {c: cell}}}, inner keys in sorted order."""
    out: dict = {}
    for key, cell in sorted(flat.items()):
        node = out
        for k in key[:-1]:
            node = node.setdefault(k, {})
        node[key[-1]] = cell
    return out


def summarize(records: list, *, models: list[str] | None = None, pair: tuple[str, str] | None = None,
              resamples: int = 10_000, level: float = 0.95, seed: int | None = None) -> Summary:
    """Tables 1 and 2 from rollout records. `models` fixes the column order (default: sorted)."""
    rates = task_rates(records)
    if not rates:
        raise UserError("no rollout outcomes to summarise" + (" (every row is an error)" if records else ""))
    present = {r.model for r in rates}
    order = [m for m in (models or []) if m in present] + sorted(present - set(models or []))
    if pair is not None:
        absent = [m for m in pair if m not in present]
        if absent:
            raise UserError(f"paired comparison needs {' and '.join(absent)}, not in the selected data "
                            f"(models: {', '.join(order)})")

    by_suite = _nest(seed_cells(rates, lambda r: (r.suite, r.model, r.horizon)))
    by_model = _nest(seed_cells(rates, lambda r: (r.model, r.horizon)))
    suites = {s: {m: by_suite[s][m] for m in order if m in by_suite[s]} for s in suite_order(by_suite)}
    overall = {m: by_model[m] for m in order}
    return Summary(
        models=order,
        horizons=sorted({r.horizon for r in rates}),
        suites=suites,
        overall=overall,
        drop=drops(overall),
        rates=rates,
        warnings=balance_warnings(records, rates),
        pair=pair,
        paired=None if pair is None else paired_diffs(rates, *pair, resamples=resamples, level=level, seed=seed),
        level=level,
    )
