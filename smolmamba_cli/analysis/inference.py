"""Paired inference for candidate vs baseline: bootstrap CIs of task contrasts, the sign-flip permutation
test, McNemar's exact test on matched trials, and Holm's adjustment. Pure functions over numpy arrays
and rollout records; rates are percentages.

A contrast is a weighted sum over horizons of (candidate - baseline), computed per task on the rates
averaged over each model's seeds: weights {N: 1} give the paired difference at N, {A: 1, B: -1} the
interaction (candidate drop A->B minus baseline drop), negative when the candidate drops less. Only the
(task, seed) cells that ran every weighted horizon enter it, so each task's contrast compares the same
seeds at every horizon.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

BOOTSTRAP_NAMES = {
    "tasks": "percentile bootstrap over tasks",
    "tasks+seeds": "two-level percentile bootstrap (tasks, then each model's seeds)",
}
EXACT_MAX_TASKS = 16  # up to 2^16 = 65,536 sign patterns are enumerated; beyond that, random flips
FLIPS = 10_000


def bootstrap_ci(values: np.ndarray, resamples: int, level: float, rng: np.random.Generator) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean: all resamples drawn at once as an (R, n) index matrix."""
    idx = rng.integers(0, len(values), size=(resamples, len(values)))
    return _percentiles(values[idx].mean(axis=1), level)


def cluster_bootstrap_ci(
    values: np.ndarray, clusters: list, resamples: int, level: float, rng: np.random.Generator
) -> tuple[float, float]:
    """Percentile bootstrap CI of the mean of `values` whose entries sharing a cluster are not independent
    (e.g. several perturbations of one base task): whole clusters are resampled, and a resample's mean
    is over every value of its drawn clusters. With one value per cluster it is bootstrap_ci, draw for draw."""
    index: dict = {}
    which = np.array([index.setdefault(c, len(index)) for c in clusters])
    sums = np.bincount(which, weights=values, minlength=len(index))
    counts = np.bincount(which, minlength=len(index))
    idx = rng.integers(0, len(index), size=(resamples, len(index)))
    return _percentiles(sums[idx].sum(axis=1) / counts[idx].sum(axis=1), level)


def _percentiles(stats: np.ndarray, level: float) -> tuple[float, float]:
    low, high = np.nanquantile(stats, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


# --- task x seed grids ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Contrast:
    """Per-task contrast values of one (baseline, candidate) pair, and the grids they come from."""

    tasks: list[tuple[str, int]]
    weights: np.ndarray  # (H,) over `horizons`
    horizons: list[int]
    base: np.ndarray  # (H, T, S_baseline) rates, NaN where a seed did not run a task at every horizon
    cand: np.ndarray  # (H, T, S_candidate)
    left_out: int = 0  # (model, task, seed) cells with rollouts that are not in the grids (see contrast)

    def model_values(self, grid: np.ndarray) -> np.ndarray:
        """(T,) the weighted sum over horizons of each task's rate averaged over the seeds that ran it."""
        return weighted(self.weights, np.nanmean(grid, axis=2))

    @property
    def per_task(self) -> np.ndarray:
        """(T,) candidate minus baseline contrast of each task."""
        return weighted(self.weights, np.nanmean(self.cand, axis=2) - np.nanmean(self.base, axis=2))


def weighted(weights: np.ndarray, by_horizon: np.ndarray) -> np.ndarray:
    """sum_h w_h x_h over the first axis, written out so a single weight of 1 returns x_h bit for bit."""
    out = by_horizon[0] if weights[0] == 1 else weights[0] * by_horizon[0]
    for w, x in zip(weights[1:], by_horizon[1:]):
        out = out + w * x
    return out


def contrast(rates: Iterable, baseline: str, candidate: str, weights: dict[int, float]) -> Contrast | None:
    """The grids of the tasks both models ran at every weighted horizon; None if there is no such task.

    A (task, seed) cell enters only if that seed ran the task at every weighted horizon: averaging each
    horizon over whichever seeds ran it would difference one set of seeds at A against another at B
    (an interrupted sweep). The cells left out, for that or because the other model lacks the task,
    are counted in `left_out`."""
    horizons = sorted(weights)
    cells: dict[str, dict[tuple, float]] = {baseline: {}, candidate: {}}
    for r in rates:
        if r.model in cells and r.horizon in weights:
            cells[r.model][(r.horizon, r.task, r.seed)] = r.rate
    ran: dict[str, dict[tuple, set[int]]] = {m: defaultdict(set) for m in cells}  # (task, seed) -> horizons
    for m, by_key in cells.items():
        for h, task, seed in by_key:
            ran[m][(task, seed)].add(h)
    complete = {m: {key for key, hs in by_cell.items() if len(hs) == len(horizons)} for m, by_cell in ran.items()}
    tasks = sorted({t for t, _ in complete[baseline]} & {t for t, _ in complete[candidate]})
    if not tasks:
        return None
    task_set = set(tasks)
    used = {m: {(t, s) for t, s in complete[m] if t in task_set} for m in cells}

    def grid(model: str) -> np.ndarray:
        seed_list = sorted({s for _, s in used[model]})
        out = np.full((len(horizons), len(tasks), len(seed_list)), np.nan)
        hi = {h: i for i, h in enumerate(horizons)}
        ti = {t: i for i, t in enumerate(tasks)}
        si = {s: i for i, s in enumerate(seed_list)}
        for (h, task, seed), rate in cells[model].items():
            if (task, seed) in used[model]:
                out[hi[h], ti[task], si[seed]] = rate
        return out

    return Contrast(
        tasks,
        np.array([weights[h] for h in horizons], dtype=float),
        horizons,
        grid(baseline),
        grid(candidate),
        sum(len(ran[m]) - len(used[m]) for m in cells),
    )


def contrast_ci(
    c: Contrast, resamples: int, level: float, bootstrap: str, rng: np.random.Generator
) -> tuple[float, float]:
    """Percentile CI of the mean contrast; the same task resample serves both models and every horizon.

    "tasks": the tasks' seed-averaged contrasts are resampled. "tasks+seeds": in every resample each
    model's seeds are resampled too, once for all tasks and horizons (a seed is one trained network that
    ran them all), so the interval also carries the seed-to-seed variance of the mean."""
    if bootstrap == "tasks":
        return bootstrap_ci(c.per_task, resamples, level, rng)
    n_tasks = len(c.tasks)
    task_idx = rng.integers(0, n_tasks, size=(resamples, n_tasks))

    def resampled(grid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(H, R, T) every task's mean over the resample's seeds, summed one drawn seed at a time (nothing of
        size R x T x S is built); and (R, T) whether resampled seeds ran the task at every horizon."""
        n_h, n_tasks, n_seeds = grid.shape
        by_seed = grid.transpose(2, 0, 1).reshape(n_seeds, -1)  # (S, H*T)
        ran = ~np.isnan(by_seed)
        values = np.where(ran, by_seed, 0.0)
        seed_idx = rng.integers(0, n_seeds, size=(resamples, n_seeds))
        total, runs = values[seed_idx[:, 0]], ran[seed_idx[:, 0]].astype(int)
        for k in range(1, n_seeds):
            total = total + values[seed_idx[:, k]]
            runs = runs + ran[seed_idx[:, k]]
        with np.errstate(invalid="ignore", divide="ignore"):
            means = (total / runs).reshape(resamples, n_h, n_tasks).transpose(1, 0, 2)
        return means, (runs > 0).reshape(resamples, n_h, n_tasks).all(axis=1)

    cand, cand_ran = resampled(c.cand)
    base, base_ran = resampled(c.base)
    per_task = weighted(c.weights, cand - base)  # (R, T), NaN where a model's resampled seeds missed the task
    # The resample's tasks; one that none of a model's resampled seeds ran drops out of that resample.
    values = np.take_along_axis(np.nan_to_num(per_task), task_idx, axis=1)
    kept = np.take_along_axis(cand_ran & base_ran, task_idx, axis=1)
    with np.errstate(invalid="ignore"):
        return _percentiles((values * kept).sum(axis=1) / kept.sum(axis=1), level)


# --- sign-flip permutation test ------------------------------------------------------------------


@dataclass(frozen=True)
class SignFlip:
    p: float
    permutations: int
    exact: bool


def sign_flip_test(values: np.ndarray, rng: np.random.Generator, flips: int = FLIPS) -> SignFlip:
    """Two-sided test of a zero mean for paired per-task values symmetric under H0.

    Up to EXACT_MAX_TASKS tasks every sign pattern is enumerated and p is the exact share with
    |sum| >= the observed one; beyond that `flips` random patterns give p = (1 + hits) / (1 + flips),
    which never reports 0 (Phipson and Smyth 2010)."""
    values = np.asarray(values, dtype=float)
    n = len(values)
    exact = n <= EXACT_MAX_TASKS
    if exact:
        signs = 1 - 2 * ((np.arange(2**n)[:, None] >> np.arange(n)) & 1)
    else:
        signs = rng.choice(np.array([-1, 1]), size=(flips, n))
    observed = abs(values.sum())
    tol = 1e-9 * (np.abs(values).sum() + 1)  # sums of the same numbers in another order
    hits = int((np.abs(signs @ values) >= observed - tol).sum())
    p = hits / len(signs) if exact else (hits + 1) / (flips + 1)
    return SignFlip(float(p), len(signs), exact)


# --- McNemar's exact test on matched trials ------------------------------------------------------


@dataclass(frozen=True)
class McNemar:
    """Discordant trial pairs: b = the baseline succeeded and the candidate failed, c = the reverse."""

    b: int
    c: int
    n_pairs: int
    p: float
    p_holm: float


def mcnemar_p(b: int, c: int) -> float:
    """Exact two-sided McNemar p: twice the smaller binomial(b + c, 1/2) tail, capped at 1 (integers, exact)."""
    n = b + c
    if n == 0:
        return 1.0
    tail = sum(math.comb(n, k) for k in range(min(b, c) + 1))
    return min(1.0, 2 * tail / 2**n)


def holm(pvalues: list[float]) -> list[float]:
    """Holm's step-down adjustment (controls the family-wise error), in the input order."""
    return holm_array(np.asarray(pvalues, dtype=float)).tolist()


def holm_array(p: np.ndarray) -> np.ndarray:
    """Holm's adjustment of each family along the last axis (the sequential simulations adjust many at once)."""
    m = p.shape[-1]
    order = np.argsort(p, axis=-1, kind="stable")
    ranked = np.take_along_axis(p, order, axis=-1)
    adjusted = np.minimum(1.0, np.maximum.accumulate((m - np.arange(m)) * ranked, axis=-1))
    out = np.empty_like(adjusted)
    np.put_along_axis(out, order, adjusted, axis=-1)
    return out


@dataclass(frozen=True)
class TrialPairs:
    counts: dict[tuple[str, int], tuple[int, int, int]]  # (suite, horizon) -> (b, c, n_pairs)
    init_mismatch: int  # pairs whose recorded init states differ


def matched_trials(records: Iterable, baseline: str, candidate: str) -> dict[tuple, tuple[bool, bool, bool]]:
    """Match the i-th seed of each model (ascending), suite, task, horizon and trial; crashed rows left out.

    {(seed index, suite, task, horizon, trial): (baseline succeeded, candidate succeeded, the recorded init
    states differ)}, in the baseline's record order."""
    outcome: dict[str, dict[tuple, tuple[bool, int | None]]] = {baseline: {}, candidate: {}}
    for r in records:
        if r.model in outcome and r.error is None:
            outcome[r.model][(r.seed, r.suite, r.task_id, r.horizon, r.trial)] = (bool(r.success), r.init_state)
    rank = {m: {s: i for i, s in enumerate(sorted({k[0] for k in rows}))} for m, rows in outcome.items()}
    cand = {(rank[candidate][k[0]], *k[1:]): v for k, v in outcome[candidate].items()}
    out = {}
    for key, (base_ok, base_init) in outcome[baseline].items():
        matched = (rank[baseline][key[0]], *key[1:])
        other = cand.get(matched)
        if other is not None:
            cand_ok, cand_init = other
            out[matched] = (
                base_ok,
                cand_ok,
                base_init is not None and cand_init is not None and base_init != cand_init,
            )
    return out


def trial_pairs(records: Iterable, baseline: str, candidate: str) -> TrialPairs:
    """The discordant and matched pair counts per (suite, horizon) of matched_trials."""
    counts: dict[tuple[str, int], list[int]] = defaultdict(lambda: [0, 0, 0])
    mismatch = 0
    for (_, suite, _, horizon, _), (base_ok, cand_ok, differ) in matched_trials(records, baseline, candidate).items():
        cell = counts[(suite, horizon)]
        cell[0] += base_ok and not cand_ok
        cell[1] += cand_ok and not base_ok
        cell[2] += 1
        mismatch += differ
    return TrialPairs({k: tuple(v) for k, v in sorted(counts.items())}, mismatch)


def mcnemar_tests(counts: dict, keys: Iterable) -> dict:
    """McNemar per group of `counts` ({group: (b, c, n)}), Holm-adjusted over the groups as one family."""
    groups = list(keys)
    raw = [mcnemar_p(*counts[g][:2]) for g in groups]
    return {g: McNemar(*counts[g], p, adj) for g, p, adj in zip(groups, raw, holm(raw))}
