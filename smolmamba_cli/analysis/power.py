"""How many trials, seeds and tasks a comparison needs: variance components from a pilot, then the CI
half-width and power of any design. Pure functions; rates and variances in points (percent, percent^2).

The model of one model's rate on task t with training seed s (a contrast over horizons, see
analysis.inference: the rate at N, or the drop A -> B):

    x_ts = mu_t + u_s + v_ts + e_ts

mu_t the task's true value, u_s the seed's offset on every task (variance `seed`), v_ts the seed's
task-specific deviation (`seed_task`), e_ts the binomial noise of K trials (variance `within` / K,
`within` being the per-trial variance sum_N w_N^2 p(1 - p)). The paired estimate, the mean over T
tasks of candidate minus baseline each averaged over S seeds, then has variance

    between_tasks / T + sum over models [ seed / S + (seed_task + within / K) / (S T) ]

with `between_tasks` the variance over tasks of the true candidate - baseline difference. Dropping
the `seed / S` terms gives the variance the "tasks" bootstrap sees (inference for these trained
networks); keeping them, the "tasks+seeds" one (inference over retraining). Trials of the two
models are taken as independent, so shared init states can only make a real design tighter.

The components come from a two-way ANOVA (tasks x seeds, one cell each) per model, with the
binomial part subtracted; estimates below zero are set to zero.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy import stats as sps

from ..errors import ParamError, UserError
from .inference import contrast, weighted
from .spec import BOOTSTRAPS, PLANNING, InferenceSpec


@dataclass(frozen=True)
class Components:
    between_tasks: float
    seed: dict[str, float]  # per model
    seed_task: dict[str, float]
    within: dict[str, float]  # per trial
    estimate: float  # the pilot's paired contrast, candidate - baseline
    tasks: int  # the pilot's design
    seeds: int
    trials: int
    notes: list[str] = field(default_factory=list)  # full sentences: a table's caption joins them


def _unbiased_bernoulli(successes: int, trials: int) -> float:
    """p(1 - p) in points^2, unbiased from k trials: phat (1 - phat) k / (k - 1) (0 from one trial)."""
    p = successes / trials
    return 1e4 * p * (1 - p) * trials / max(trials - 1, 1)


def _anova(x: np.ndarray) -> tuple[float, float]:
    """(mean square of seeds, residual mean square) of a complete tasks x seeds table."""
    n_tasks, n_seeds = x.shape
    grand = x.mean()
    task_mean, seed_mean = x.mean(axis=1, keepdims=True), x.mean(axis=0, keepdims=True)
    ms_seed = n_tasks * float(((seed_mean - grand) ** 2).sum()) / (n_seeds - 1)
    ms_res = float(((x - task_mean - seed_mean + grand) ** 2).sum()) / ((n_tasks - 1) * (n_seeds - 1))
    return ms_seed, ms_res


def components(rates: list, baseline: str, candidate: str, weights: dict[int, float]) -> Components:
    """Estimate the components of the contrast `weights` from a pilot's per-task rates (stats.TaskRate)."""
    c = contrast(rates, baseline, candidate, weights)
    if c is None:
        raise UserError(f"{baseline} and {candidate} have no task in common at N={', '.join(map(str, weights))}")
    complete = ~(np.isnan(c.base).any(axis=(0, 2)) | np.isnan(c.cand).any(axis=(0, 2)))
    notes = []
    if not complete.all():
        notes.append(f"{int((~complete).sum())} task(s) without every seed at every horizon left out.")
    tasks = [t for t, ok in zip(c.tasks, complete) if ok]
    if len(tasks) < 2:
        raise UserError("variance components need at least 2 tasks that every seed of both models ran")
    index = {t: i for i, t in enumerate(tasks)}
    noise: dict[str, list[float]] = {baseline: [], candidate: []}
    within: dict[str, list[float]] = {baseline: [], candidate: []}
    trials = []
    per_cell: dict[tuple, list[float]] = {}
    for r in rates:
        if r.model in noise and r.horizon in weights and r.task in index:
            v = _unbiased_bernoulli(r.successes, r.trials) * weights[r.horizon] ** 2
            cell = per_cell.setdefault((r.model, r.task, r.seed), [0.0, 0.0])
            cell[0] += v
            cell[1] += v / r.trials
            trials.append(r.trials)
    for (model, _, _), (v, v_over_k) in per_cell.items():
        within[model].append(v)
        noise[model].append(v_over_k)

    seed, seed_task, task_values = {}, {}, {}
    residual_share = 0.0
    for model, grid in ((baseline, c.base), (candidate, c.cand)):
        x = weighted(c.weights, grid[:, complete, :])  # (T, S)
        task_values[model] = x.mean(axis=1)
        if x.shape[1] < 2:
            seed[model], seed_task[model] = 0.0, 0.0
            residual_share += float(np.mean(noise[model]))
            notes.append(f"{model} has one seed: its seed components are not estimable and taken as 0.")
            continue
        ms_seed, ms_res = _anova(x)
        binomial = float(np.mean(noise[model]))
        seed[model] = max(0.0, (ms_seed - ms_res) / x.shape[0])
        seed_task[model] = max(0.0, ms_res - binomial)
        if ms_res < binomial:
            notes.append(
                f"{model}'s rates vary less between seeds than independent trials would: the binomial "
                "part is kept whole, so the plan errs on the safe side."
            )
        # What the prediction assumes each model adds to the spread of the task means.
        residual_share += (seed_task[model] + binomial) / x.shape[1]
    spread = float(np.var(task_values[candidate] - task_values[baseline], ddof=1))
    n_seeds = min(c.base.shape[2], c.cand.shape[2])
    return Components(
        between_tasks=max(0.0, spread - residual_share),
        seed=seed,
        seed_task=seed_task,
        within={m: float(np.mean(v)) for m, v in within.items()},
        estimate=float((task_values[candidate] - task_values[baseline]).mean()),
        tasks=len(tasks),
        seeds=n_seeds,
        trials=int(np.bincount(trials).argmax()),
        notes=notes,
    )


def assumed(
    rates: list[float],
    weights: list[float],
    *,
    task_sd: float,
    seed_sd: float,
    baseline: str,
    candidate: str,
    design: tuple[int, int, int],
) -> Components:
    """Components from given rates (%, baseline's then candidate's at each weighted horizon) and assumed
    spreads: the binomial part follows from the rates; `task_sd` is the sd over tasks of the true
    difference, `seed_sd` that of a model's mean between seeds (points)."""
    k = len(weights)
    if len(rates) != 2 * k or any(not 0 <= r <= 100 for r in rates):
        raise ParamError(
            "rates",
            f"needs {2 * k} percentages (baseline then candidate"
            f"{' at each horizon' if k > 1 else ''}), got {', '.join(map(str, rates)) or 'none'}",
        )
    for name, sd in (("task_sd", task_sd), ("seed_sd", seed_sd)):
        if sd < 0:
            raise ParamError(name, f"must be >= 0, got {sd}")
    per_model = {baseline: rates[:k], candidate: rates[k:]}
    within = {m: sum(w * w * p * (100 - p) for w, p in zip(weights, ps)) for m, ps in per_model.items()}
    estimate = sum(w * (c - b) for w, b, c in zip(weights, per_model[baseline], per_model[candidate]))
    notes = [] if task_sd or seed_sd else ["No task or seed spread given: the binomial part alone, a best case."]
    return Components(
        task_sd**2,
        {m: seed_sd**2 for m in per_model},
        {m: 0.0 for m in per_model},
        within,
        estimate,
        *design,
        notes=notes,
    )


def _z(level: float) -> float:
    return float(sps.norm.ppf((1 + level) / 2))


def variance(c: Components, tasks: int, seeds: int, trials: int, bootstrap: str = PLANNING.bootstrap) -> float:
    """Variance (points^2) of the paired contrast with this design."""
    if bootstrap not in BOOTSTRAPS:
        raise ParamError("bootstrap", f"must be one of {', '.join(BOOTSTRAPS)} (got {bootstrap!r})")
    if min(tasks, seeds, trials) < 1:
        raise UserError("tasks, seeds and trials must be >= 1")
    seed_term = sum(c.seed.values()) / seeds if bootstrap == "tasks+seeds" else 0.0
    cell = sum(c.seed_task[m] + c.within[m] / trials for m in c.within)
    return c.between_tasks / tasks + seed_term + cell / (seeds * tasks)


def half_width(c: Components, tasks: int, seeds: int, trials: int, spec: InferenceSpec = PLANNING) -> float:
    """The normal-approximation CI half-width (points) of the paired contrast at spec.level."""
    return _z(spec.level) * math.sqrt(variance(c, tasks, seeds, trials, spec.bootstrap))


def power(
    c: Components,
    effect: float,
    tasks: int,
    seeds: int,
    trials: int,
    spec: InferenceSpec = PLANNING,
) -> float:
    """Chance that a two-sided test at 1 - spec.level rejects when the true contrast is `effect` points."""
    se = math.sqrt(variance(c, tasks, seeds, trials, spec.bootstrap))
    if se == 0:
        return 1.0 if effect else 1 - spec.level
    z = _z(spec.level)
    return float(sps.norm.cdf(abs(effect) / se - z) + sps.norm.cdf(-abs(effect) / se - z))


@dataclass(frozen=True)
class Needed:
    """The smallest value of one design factor (the others fixed) reaching a target half-width."""

    factor: str  # "trials", "seeds" or "tasks"
    value: int | None  # None: unreachable however large, see `floor`
    floor: float  # the half-width as that factor grows without bound


def needed(
    c: Components,
    target: float,
    tasks: int,
    seeds: int,
    trials: int,
    spec: InferenceSpec = PLANNING,
) -> list[Needed]:
    """For each factor in turn, its smallest value for a half-width <= target, the other two fixed."""
    if target <= 0:
        raise ParamError("target", f"must be > 0 points, got {target}")
    z = _z(spec.level)
    budget = (target / z) ** 2
    seed_var = sum(c.seed.values()) if spec.bootstrap == "tasks+seeds" else 0.0
    seed_task, within = sum(c.seed_task.values()), sum(c.within.values())
    # Each factor n enters as  fixed + scaled / n:  solve fixed + scaled / n <= budget.
    forms = {
        "trials": (c.between_tasks / tasks + seed_var / seeds + seed_task / (seeds * tasks), within / (seeds * tasks)),
        "seeds": (c.between_tasks / tasks, seed_var + (seed_task + within / trials) / tasks),
        "tasks": (seed_var / seeds, c.between_tasks + (seed_task + within / trials) / seeds),
    }
    out = []
    for factor, (fixed, scaled) in forms.items():
        floor = z * math.sqrt(fixed)
        if scaled == 0:
            out.append(Needed(factor, 1 if fixed <= budget else None, floor))
        elif fixed >= budget:
            out.append(Needed(factor, None, floor))
        else:
            out.append(Needed(factor, max(1, math.ceil(scaled / (budget - fixed) - 1e-9)), floor))
    return out


@dataclass(frozen=True)
class Design:
    tasks: int
    seeds: int
    trials: int  # per task and seed
    half_width: float
    power: float | None  # against the effect asked for

    @property
    def rollouts(self) -> int:
        """Rollouts per model and horizon."""
        return self.tasks * self.seeds * self.trials


def designs(
    c: Components,
    tasks: list[int],
    seeds: list[int],
    trials: list[int],
    spec: InferenceSpec = PLANNING,
    *,
    effect: float | None = None,
) -> list[Design]:
    """Every combination of the given design factors, with its half-width and power."""
    spec.check()
    return [
        Design(
            t,
            s,
            k,
            half_width(c, t, s, k, spec),
            None if effect is None else power(c, effect, t, s, k, spec),
        )
        for t in tasks
        for s in seeds
        for k in trials
    ]


@dataclass(frozen=True)
class PowerAnalysis:
    """What `smva power` reports: the components of a contrast, the designs tried, and what a target needs."""

    components: Components
    contrast: str  # e.g. "M1−B0 at N=50"
    source: str  # where the components come from, capitalised: a table's note starts with it
    designs: list[Design]
    needed: list[Needed] | None
    target: float | None
    design: tuple[int, int, int]  # (tasks, seeds, trials) the needed sizes hold the other factors at
    spec: InferenceSpec  # its level and bootstrap
    effect: float | None


def analyse(
    rates: list | None,
    *,
    baseline: str,
    candidate: str,
    horizon: int | None = None,
    interaction: tuple[int, int] | None = None,
    given: list[float] | None = None,
    task_sd: float = 0.0,
    seed_sd: float = 0.0,
    tasks: list[int] | None = None,
    seeds: list[int] | None = None,
    trials: list[int] | None = None,
    target: float | None = None,
    effect: float | None = None,
    spec: InferenceSpec = PLANNING,
) -> PowerAnalysis:
    """From pilot `rates` (stats.TaskRate) or, without them, from `given` rates and assumed spreads (the
    paper's design, 40 tasks x 3 seeds x 10 trials, is then the default): the paired difference at
    `horizon` (default: the pilot's largest) or the `interaction` A -> B."""
    if interaction is not None:
        a, b = interaction
        if not a < b:
            raise ParamError("interaction", f"A,B needs A < B, got {a},{b}")
        weights, contrast = {a: 1.0, b: -1.0}, f"{candidate}−{baseline} drop N={a}→{b}"
    if given is not None:
        weight_list = [1.0, -1.0] if interaction is not None or len(given) == 4 else [1.0]
        if interaction is None:
            contrast = f"{candidate}−{baseline}" + (" drop" if len(weight_list) == 2 else "")
        c = assumed(
            given,
            weight_list,
            task_sd=task_sd,
            seed_sd=seed_sd,
            baseline=baseline,
            candidate=candidate,
            design=(40, 3, 10),
        )
        source = f"From given rates {', '.join(f'{r:g}' for r in given)}% (task sd {task_sd:g}, seed sd {seed_sd:g})"
    else:
        if interaction is None:
            horizons = sorted({r.horizon for r in rates})
            h = horizons[-1] if horizon is None else horizon
            if h not in horizons:
                raise ParamError("horizon", f"{h} not in the pilot (horizons: {', '.join(map(str, horizons))})")
            weights, contrast = {h: 1.0}, f"{candidate}−{baseline} at N={h}"
        c = components(rates, baseline, candidate, weights)
        source = f"Pilot: {c.tasks} tasks, {c.seeds} seeds, {c.trials} trials per task"
    tasks, seeds = tasks or [c.tasks], seeds or [c.seeds]
    trials = trials or [c.trials, 2 * c.trials, 5 * c.trials]
    first = (tasks[0], seeds[0], trials[0])
    return PowerAnalysis(
        c,
        contrast,
        source,
        designs(c, tasks, seeds, trials, spec, effect=effect),
        None if target is None else needed(c, target, *first, spec),
        target,
        first,
        spec,
        effect,
    )


def sequential_design(
    analysis: PowerAnalysis,
    baseline_rates: tuple[float, float],
    *,
    cells: int = 1,
    alpha: float = 0.05,
    sweeps: int = 2000,
    seed: int = 0,
):
    """`smva power --sequential`: the paired sequential test (analysis.sequential.simulate) at the analysis'
    effect (the pilot's estimate unless one was given) in one of the `cells` a sweep tests as one Holm
    family (the others null), the analysis' first design as the budget (its trials are the rounds), and the
    difference's spread over tasks of the analysis; `baseline_rates` is the baseline's rate and its sd over
    tasks (points, see baseline_spread)."""
    from .sequential import simulate

    c = analysis.components
    tasks, seeds, trials = analysis.design
    return simulate(
        baseline_rates[0],
        c.estimate if analysis.effect is None else analysis.effect,
        task_sd=math.sqrt(c.between_tasks),
        base_sd=baseline_rates[1],
        tasks=tasks,
        seeds=seeds,
        rounds=trials,
        cells=cells,
        alpha=alpha,
        sweeps=sweeps,
        seed=seed,
    )


def baseline_spread(rates: list, baseline: str, horizon: int | None = None) -> tuple[float, float]:
    """The mean over tasks of the baseline's rate (each task over its seeds) at `horizon` (default: the
    pilot's largest, as `analyse` takes it) and its sd over tasks, in points."""
    h = max(r.horizon for r in rates) if horizon is None else horizon
    by_task: dict = {}
    for r in rates:
        if r.model == baseline and r.horizon == h:
            by_task.setdefault(r.task, []).append(r.rate)
    if not by_task:
        raise UserError(f"{baseline} has no rollouts at N={h}")
    means = np.array([np.mean(v) for v in by_task.values()])
    return float(means.mean()), float(means.std(ddof=1)) if len(means) > 1 else 0.0
