"""Success-rate statistics of the paper's Tables 1 and 2, as pure functions over rollout records.

Rates are percentages (0-100). A seed's value over a set of tasks is the mean of its per-task rates
(each the mean over trials); a cell reports the mean and the population std (ddof=0, as the paper
does) of those values over seeds. Crashed rollouts (error set) are not outcomes and are left out.
summarize() also gives every rate its interval (analysis.intervals) and, for a (baseline, candidate)
pair or a baseline and several candidates (compare), the paired differences, the interaction and
McNemar's tests (analysis.inference).
"""

from __future__ import annotations

import dataclasses
from collections import Counter, defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import numpy as np

from ..errors import ParamError, UserError
from ..libero.suites import BASE_SUITES, Task
from ..metaworld.suites import SUITES as METAWORLD_SUITES
from ..metaworld.suites import as_reported
from .inference import (
    BOOTSTRAP_NAMES,
    EXACT_MAX_TASKS,
    FLIPS,
    McNemar,
    contrast,
    contrast_ci,
    mcnemar_tests,
    sign_flip_test,
    trial_pairs,
)
from .intervals import INTERVAL_NAMES, Proportion, proportions
from .spec import InferenceSpec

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
        """The unit the paired comparison resamples."""
        return Task(self.suite, self.task_id)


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
class Interaction:
    """Candidate's drop from horizon A to B minus the baseline's (negative: the candidate drops less)."""

    baseline_drop: float
    candidate_drop: float
    diff: float
    ci_low: float
    ci_high: float
    p: float  # sign-flip permutation test over tasks
    resamples: int
    bootstrap: str
    n_tasks: int
    permutations: int  # sign patterns the p-value counts over
    exact: bool  # every pattern enumerated
    left_out: int  # (model, task, seed) cells with rollouts not in it (a horizon, or the other model, missing)


@dataclass(frozen=True)
class Comparison:
    """One candidate against the baseline (compare): per horizon the paired difference and McNemar's test
    (per suite too with by_suite), whose Holm adjustment is over every candidate's tests as one family; the
    interaction; and the drop difference of Table 1 (the interaction from the smallest to the largest
    horizon; None without a task both ran at both)."""

    paired: dict[int, PairedDiff]
    mcnemar: dict[int, McNemar]
    interaction: dict[tuple[int, int], Interaction] | None = None
    mcnemar_by_suite: dict[str, dict[int, McNemar]] | None = None
    drop_difference: Interaction | None = None


@dataclass(frozen=True)
class Summary:
    models: list[str]
    horizons: list[int]
    suites: dict[str, dict[str, dict[int, CellStats]]]  # suite -> model -> horizon
    overall: dict[str, dict[int, CellStats]]  # model -> horizon, over every selected task
    drop: dict[str, float]  # model -> the drop from the smallest horizon to the largest (see drops)
    rates: list[TaskRate]
    warnings: list[str]
    baseline: str | None = None  # of the paired comparison, when one was asked
    comparisons: dict[str, Comparison] | None = None  # candidate -> its comparison with the baseline, as asked
    spec: InferenceSpec = InferenceSpec()  # of every interval and test
    # Trials pooled over tasks and seeds: suite -> model -> horizon, and model -> horizon over every task.
    pooled_suites: dict[str, dict[str, dict[int, Proportion]]] | None = None
    pooled_overall: dict[str, dict[int, Proportion]] | None = None
    # (model, suite, task_id, horizon) -> trials pooled over seeds; (model, seed, suite, task_id, horizon) -> one seed.
    per_task: dict[tuple, Proportion] | None = None
    per_task_seed: dict[tuple, Proportion] | None = None
    drop_left_out: dict[str, int] = field(default_factory=dict)  # model -> cells without both horizons

    @property
    def candidates(self) -> list[str]:
        return list(self.comparisons or ())

    @property
    def pair(self) -> tuple[str, str] | None:
        """(baseline, candidate) of a comparison with one candidate; None without a comparison."""
        return None if self.comparisons is None else (self.baseline, self._single("pair"))

    # A comparison with one candidate reads as before there were several: summary.paired, .mcnemar, ...
    paired = property(lambda self: self._one("paired"))
    interaction = property(lambda self: self._one("interaction"))
    mcnemar = property(lambda self: self._one("mcnemar"))
    mcnemar_by_suite = property(lambda self: self._one("mcnemar_by_suite"))
    drop_difference = property(lambda self: self._one("drop_difference"))

    def _single(self, name: str) -> str:
        if len(self.comparisons) != 1:
            raise AttributeError(f"Summary.{name}: {len(self.comparisons)} candidates, see Summary.comparisons")
        return next(iter(self.comparisons))

    def _one(self, name: str):
        return None if self.comparisons is None else getattr(self.comparisons[self._single(name)], name)

    def methods(self) -> dict:
        """Every method and parameter behind the numbers, so a table can be cited as it stands."""
        spec = self.spec
        out = {
            "level": spec.level,
            "interval": spec.interval,
            "interval_method": INTERVAL_NAMES[spec.interval],
            "drop": DROP_METHOD,
            "drop_left_out": self.drop_left_out,
        }
        if self.comparisons is not None:
            several = len(self.comparisons) > 1
            by_suite = any(c.mcnemar_by_suite is not None for c in self.comparisons.values())
            out |= {
                "baseline": self.baseline,
                # One candidate keeps the key it always had; several are listed in the order asked.
                **({"candidates": self.candidates} if several else {"candidate": self.candidates[0]}),
                "bootstrap": spec.bootstrap,
                "bootstrap_method": BOOTSTRAP_NAMES[spec.bootstrap],
                "resamples": spec.resamples,
                "seed": spec.seed,
                "pairing": "tasks averaged over seeds (bootstrap, permutation); trials "
                "matched by seed index (i-th seed of each, ascending), suite, task and trial (McNemar)",
                "permutation": f"sign flips of the per-task contrasts: exact up to {EXACT_MAX_TASKS} tasks, "
                f"else {FLIPS} random flips",
                "mcnemar": "exact two-sided (binomial on the discordant pairs)",
                "holm": f"across {'candidates x ' * several}horizons"
                + (f", and across {'candidates x ' * several}suites x horizons (by suite)" if by_suite else ""),
            }
        return out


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


DROP_METHOD = (
    "per model: each seed's mean over its tasks of the rate at the smallest horizon minus at the largest, "
    "averaged over seeds; only (task, seed) cells that ran both horizons"
)


def drops(rates: Iterable[TaskRate], models: list[str], horizons: list[int]) -> tuple[dict[str, float], dict]:
    """Each model's drop (DROP_METHOD) from horizons[0] to horizons[-1], for models with a cell that ran
    both; and per model the (task, seed) cells left out for running only one. Differencing the two table
    means instead would compare different seeds when one seed ran only one of the horizons."""
    if len(horizons) < 2:
        return {}, {}
    first, last = horizons[0], horizons[-1]
    at: dict[tuple, dict[int, float]] = defaultdict(dict)  # (model, seed, task) -> horizon -> rate
    for r in rates:
        if r.horizon in (first, last):
            at[(r.model, r.seed, r.task)][r.horizon] = r.rate
    per_seed: dict[str, dict[int, list[float]]] = defaultdict(lambda: defaultdict(list))
    left_out: Counter = Counter()
    for (model, seed, _), by_h in sorted(at.items()):
        if len(by_h) == 2:
            per_seed[model][seed].append(by_h[first] - by_h[last])
        else:
            left_out[model] += 1
    drop = {m: float(np.mean([np.mean(v) for v in per_seed[m].values()])) for m in models if m in per_seed}
    return drop, {m: left_out[m] for m in models if left_out[m]}


def paired_diffs(
    rates: list[TaskRate], baseline: str, candidate: str, spec: InferenceSpec = InferenceSpec()
) -> dict[int, PairedDiff]:
    """Per horizon, candidate - baseline over the tasks both ran, with a bootstrap CI over tasks."""
    spec.check()
    out: dict[int, PairedDiff] = {}
    for h in sorted({r.horizon for r in rates}):
        c = contrast(rates, baseline, candidate, {h: 1.0})
        if c is None:
            continue
        # A fresh generator per horizon: a horizon's CI does not depend on which others were selected.
        low, high = contrast_ci(c, spec.resamples, spec.level, spec.bootstrap, np.random.default_rng(spec.seed))
        b, d = c.model_values(c.base), c.per_task
        out[h] = PairedDiff(
            float(b.mean()),
            float(c.model_values(c.cand).mean()),
            float(d.mean()),
            low,
            high,
            len(c.tasks),
            spec.resamples,
        )
    if not out:
        raise UserError(f"{baseline} and {candidate} have no task at a common horizon to compare")
    return out


def interaction(
    rates: list[TaskRate],
    baseline: str,
    candidate: str,
    horizons: tuple[int, int],
    spec: InferenceSpec = InferenceSpec(),
) -> Interaction:
    """The difference of drops from horizon A to B over the tasks both models ran at both.

    CI: the bootstrap of `spec`; p: the sign-flip permutation test of the per-task contrasts."""
    spec.check()
    a, b = horizons
    c = contrast(rates, baseline, candidate, {a: 1.0, b: -1.0})
    if c is None:
        raise UserError(f"{baseline} and {candidate} have no task run at both N={a} and N={b}")
    low, high = contrast_ci(c, spec.resamples, spec.level, spec.bootstrap, np.random.default_rng(spec.seed))
    d = c.per_task
    test = sign_flip_test(d, np.random.default_rng(spec.seed))
    return Interaction(
        float(c.model_values(c.base).mean()),
        float(c.model_values(c.cand).mean()),
        float(d.mean()),
        low,
        high,
        test.p,
        spec.resamples,
        spec.bootstrap,
        len(c.tasks),
        test.permutations,
        test.exact,
        c.left_out,
    )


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
    missing = [
        f"{m} seed {s} N={h} {suite} task {t}"
        for m in sorted(seeds_of)
        for s in sorted(seeds_of[m])
        for h in horizons
        for suite, t in tasks
        if (m, s, h, (suite, t)) not in present
    ]
    if missing:
        warnings.append(
            f"{len(missing)} (model, seed, horizon, task) combination(s) have no outcomes: {_listing(missing)}"
        )
    return warnings


def absent_horizons(asked: Iterable[int] | None, rates: Iterable[TaskRate]) -> list[str]:
    """A warning naming the horizons asked for that have no outcome in the selection (else they would just
    be missing from the tables)."""
    present = {r.horizon for r in rates}
    absent = [h for h in dict.fromkeys(asked or []) if h not in present]
    if not absent:
        return []
    shown, kept = (", ".join(f"N={h}" for h in hs) for hs in (absent, sorted(present)))
    return [f"no rollouts at {shown} in the selection, left out: the tables show {kept}"]


def suite_order(suites: Iterable[str]) -> list[str]:
    """LIBERO's order (Spatial, Object, Goal, Long) first, then Meta-World's (easy to very hard), anything
    else after."""
    known = [s for s in (*BASE_SUITES, *METAWORLD_SUITES) if s in suites]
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


def pooled_counts(rates: Iterable[TaskRate], key: Callable[[TaskRate], tuple]) -> dict[tuple, tuple[int, int]]:
    """(successes, trials) added up over the rates of each group."""
    out: dict[tuple, list[int]] = defaultdict(lambda: [0, 0])
    for r in rates:
        c = out[key(r)]
        c[0] += r.successes
        c[1] += r.trials
    return {k: tuple(v) for k, v in out.items()}


def interaction_horizons(horizons: list[int], asked: tuple[int, int] | None) -> tuple[int, int] | None:
    """The horizons A < B of the interaction: those asked for, else the smallest and the largest."""
    if asked is None:
        return (horizons[0], horizons[-1]) if len(horizons) > 1 else None
    a, b = asked
    if not a < b:
        raise ParamError("interaction", f"A,B needs A < B, got {a},{b}")
    absent = [str(h) for h in asked if h not in horizons]
    if absent:
        raise ParamError(
            "interaction",
            f"horizon(s) {', '.join(absent)} not in the selected data (horizons: {', '.join(map(str, horizons))})",
        )
    return asked


def compare(
    records: list,
    rates: list[TaskRate],
    baseline: str,
    candidates: list[str],
    spec: InferenceSpec = InferenceSpec(),
    *,
    interaction_at: tuple[int, int] | None = None,
    by_suite: bool = False,
) -> tuple[dict[str, Comparison], list[str]]:
    """Each candidate against the baseline (summarize's `pair`), and the warnings the comparisons give.

    McNemar's tests are Holm-adjusted as one family over every candidate and horizon (k candidates at H
    horizons: k*H tests), and with by_suite over every candidate, suite and horizon: adding a candidate
    makes each test's adjustment stricter, as many comparisons should. With one candidate this is the
    comparison summarize has always made. The bootstrap and the permutation test draw afresh for each
    candidate, so a candidate's intervals do not depend on which others are compared."""
    horizons = sorted({r.horizon for r in rates})
    at = interaction_horizons(horizons, interaction_at)
    span = (horizons[0], horizons[-1])
    warnings: list[str] = []
    parts: dict[str, tuple] = {}
    per_horizon: dict[tuple[str, int], list[int]] = {}  # (candidate, horizon) -> (b, c, pairs)
    per_suite: dict[tuple[str, str, int], tuple[int, int, int]] = {}  # (candidate, suite, horizon) -> (b, c, pairs)
    for cand in candidates:
        paired = paired_diffs(rates, baseline, cand, spec)
        asked = None
        if at is not None:
            try:
                asked = {at: interaction(rates, baseline, cand, at, spec)}
            except UserError as exc:  # the default horizons are a convenience: without them, no interaction
                if interaction_at is not None:
                    raise
                warnings.append(f"no interaction: {exc}")
        # Table 1's drop row differences the smallest and largest horizons: that interaction, computed once.
        computed = dict(asked or {})
        if len(horizons) > 1 and span not in computed:
            try:
                computed[span] = interaction(rates, baseline, cand, span, spec)
            except UserError:
                pass  # no task both models ran at both: the table shows no difference
        of = "" if len(candidates) == 1 else f" of {cand} vs {baseline}"
        for (a, b), it in computed.items():
            if it.left_out:
                warnings.append(
                    f"the N={a}→{b} interaction{of} leaves out {it.left_out} (model, task, seed) cell(s) that lack "
                    f"one of the horizons, or whose task the other model lacks: it is over {it.n_tasks} task(s)"
                )
        pairs = trial_pairs(records, baseline, cand)
        for (suite, h), counts in pairs.counts.items():
            total = per_horizon.setdefault((cand, h), [0, 0, 0])
            total[:] = [x + y for x, y in zip(total, counts)]
            per_suite[(cand, suite, h)] = counts
        if pairs.init_mismatch:
            warnings.append(
                f"{pairs.init_mismatch} matched trial pair(s) of {baseline} and {cand} have different "
                "recorded init states: McNemar's pairing assumes they share one"
            )
        if not pairs.counts:
            warnings.append(
                f"no trial of {baseline} matches one of {cand} (seed index, suite, task, horizon, "
                "trial): no McNemar test"
            )
        parts[cand] = (paired, asked, computed.get(span))
    tests = mcnemar_tests(per_horizon, sorted(per_horizon, key=lambda k: (candidates.index(k[0]), k[1])))
    suite_tests = mcnemar_tests(per_suite, per_suite) if by_suite else {}
    out = {}
    for cand, (paired, asked, drop_difference) in parts.items():
        mine = {k[1:]: t for k, t in suite_tests.items() if k[0] == cand}
        by_suite_tests = (
            {s: {h: t for (s2, h), t in mine.items() if s2 == s} for s in suite_order({s for s, _ in mine})}
            if by_suite
            else None
        )
        out[cand] = Comparison(
            paired,
            {h: t for (c, h), t in tests.items() if c == cand},
            asked,
            by_suite_tests,
            drop_difference,
        )
    return out, warnings


def _by_difficulty(record):
    suite, task_id = as_reported(record.suite, record.task_id)
    return record if suite == record.suite else dataclasses.replace(record, suite=suite, task_id=task_id)


def summarize(
    records: list,
    spec: InferenceSpec = InferenceSpec(),
    *,
    models: list[str] | None = None,
    pair: tuple[str, str] | None = None,
    interaction_at: tuple[int, int] | None = None,
    by_suite: bool = False,
    per_task: bool = False,
    asked_horizons: list[int] | None = None,
) -> Summary:
    """Tables 1 and 2 from rollout records, the intervals of every rate and, with `pair`, the paired
    differences, the interaction and McNemar's tests.

    Args:
        records: R rollout records (results.records.RolloutRecord or alike: model, seed, suite, task_id,
            horizon, trial, success, error, init_state); crashed ones (error set) are left out.
        spec: how every interval and test is computed (resamples, level, seed, bootstrap, interval).
        models: the column order (default: sorted); models not named follow, sorted.
        pair: (baseline, candidate) model labels for the paired comparison, or (baseline, candidate,
            candidate, ...) to compare several candidates with one baseline (compare); None: none.
        interaction_at: horizons (A, B), A < B, of the interaction (default: the smallest and largest);
            needs `pair`.
        by_suite: McNemar per (suite, horizon) too, Holm over all of them; needs `pair`.
        per_task: every task's rate with its interval, pooled over seeds and per seed.
        asked_horizons: the horizons the records were selected by; those none of them has are named in a
            warning.

    Returns:
        Summary over M models, H horizons (sorted) and S suites (LIBERO's order first): `suites`
        suite -> model -> horizon -> CellStats and `overall` model -> horizon -> CellStats (mean and
        population std over seeds of each seed's mean task rate, in %); the pooled rates with their
        intervals in the same nesting; `rates`, one TaskRate per (model, seed, suite, task, horizon);
        with `pair`, `baseline` and `comparisons` candidate -> Comparison: `paired` horizon -> PairedDiff,
        `interaction` (A, B) -> Interaction and `mcnemar` horizon -> McNemar (`mcnemar_by_suite` suite ->
        horizon -> McNemar with by_suite), Holm over every candidate's tests (with one candidate,
        summary.paired etc. read them directly); and
        `warnings`, everything that makes the grid less than full and balanced.

    Raises:
        UserError: no outcome, or a model of `pair` not in the records. ParamError: a bad `spec` field,
            or interaction_at/by_suite without a pair.
    """
    # Meta-World MT50's rows are tabled by difficulty, as SmolVLA reports them (the overall row: all 50).
    records = [_by_difficulty(r) for r in records]
    rates = task_rates(records)
    if not rates:
        raise UserError("no rollout outcomes to summarise" + (" (every row is an error)" if records else ""))
    present = {r.model for r in rates}
    order = [m for m in (models or []) if m in present] + sorted(present - set(models or []))
    if pair is not None:
        repeated = [m for m in dict.fromkeys(pair) if pair.count(m) > 1]
        if len(pair) > 2 and repeated:  # one candidate may be its own baseline, as it always could
            raise UserError(f"the baseline and the candidates must differ: {', '.join(repeated)} named more than once")
        absent = [m for m in pair if m not in present]
        if absent:
            raise UserError(
                f"paired comparison needs {' and '.join(absent)}, not in the selected data (models: {', '.join(order)})"
            )
    elif interaction_at is not None or by_suite:
        raise ParamError("interaction" if interaction_at is not None else "by_suite", "needs a baseline/candidate pair")
    spec.check()
    level, interval = spec.level, spec.interval
    horizons = sorted({r.horizon for r in rates})

    by_suite_cells = _nest(seed_cells(rates, lambda r: (r.suite, r.model, r.horizon)))
    by_model = _nest(seed_cells(rates, lambda r: (r.model, r.horizon)))
    suites = {
        s: {m: by_suite_cells[s][m] for m in order if m in by_suite_cells[s]} for s in suite_order(by_suite_cells)
    }
    overall = {m: by_model[m] for m in order}
    pooled_suite = _nest(proportions(pooled_counts(rates, lambda r: (r.suite, r.model, r.horizon)), level, interval))
    pooled_model = _nest(proportions(pooled_counts(rates, lambda r: (r.model, r.horizon)), level, interval))
    warnings = absent_horizons(asked_horizons, rates) + balance_warnings(records, rates)
    drop, drop_left_out = drops(rates, order, horizons)
    if drop_left_out:
        warnings.append(
            f"the N={horizons[0]}→{horizons[-1]} drops leave out the (task, seed) cells that ran only one of the "
            f"two horizons: {', '.join(f'{n} of {m}' for m, n in drop_left_out.items())}"
        )
    extra: dict = {}
    if per_task:
        extra["per_task"] = proportions(
            pooled_counts(rates, lambda r: (r.model, r.suite, r.task_id, r.horizon)), level, interval
        )
        extra["per_task_seed"] = proportions(
            {(r.model, r.seed, r.suite, r.task_id, r.horizon): (r.successes, r.trials) for r in rates}, level, interval
        )
    if pair is not None:
        baseline, *candidates = pair
        extra["baseline"] = baseline
        extra["comparisons"], notes = compare(
            records, rates, baseline, candidates, spec, interaction_at=interaction_at, by_suite=by_suite
        )
        warnings += notes
    return Summary(
        models=order,
        horizons=horizons,
        suites=suites,
        overall=overall,
        drop=drop,
        drop_left_out=drop_left_out,
        rates=rates,
        warnings=warnings,
        spec=spec,
        pooled_suites={s: {m: pooled_suite[s][m] for m in order if m in pooled_suite[s]} for s in suites},
        pooled_overall={m: pooled_model[m] for m in order},
        **extra,
    )
