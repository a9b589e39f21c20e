"""Robustness under LIBERO-PRO perturbations, per model and horizon, as pure functions over task rates.

A perturbed suite is compared with its base suite task by task: each perturbed task that maps to a
base task (the mapping is the registry's, libero.suites.base_task_map) forms a pair, and a
model's rates on the two (each averaged over its seeds) give the pair's difference. The drop is the
base rate minus the perturbed rate, in points (positive: worse under the perturbation), with a
percentile bootstrap CI; `rate` and `base_rate` are means over the same pairs. The model difference
in the drop (candidate minus baseline) uses the pairs both models have. A family row pools the pairs
of every suite of that family.

The pairs of one base task share its base rate and its difficulty, so they are not independent: the
bootstrap resamples base tasks, each with all its pairs (a cluster bootstrap). A family row holds
every base task about once per suite; resampling its pairs as independent gave intervals about
half as wide as they are. Where each base task has one pair this is the bootstrap over pairs.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ..errors import UserError, param
from .inference import cluster_bootstrap_ci
from .spec import InferenceSpec
from .stats import TaskRate, absent_horizons, task_means


@dataclass(frozen=True)
class Perturbation:
    """What the registry says about a stored suite: its base suite, family, and task mapping."""

    suite: str
    base: str
    family: str
    task_map: dict[int, int]  # perturbed task -> base task


@dataclass(frozen=True)
class Drop:
    rate: float  # perturbed success (%), over the paired tasks
    base_rate: float  # base-suite success (%) of the same pairs
    drop: float  # base_rate - rate
    ci_low: float
    ci_high: float
    n_tasks: int  # pairs
    n_base_tasks: int  # the base tasks they perturb: what the bootstrap resamples


@dataclass(frozen=True)
class DropDiff:
    """Candidate's drop minus baseline's drop (negative: the candidate loses less)."""

    diff: float
    ci_low: float
    ci_high: float
    n_tasks: int
    n_base_tasks: int


@dataclass(frozen=True)
class Robustness:
    models: list[str]
    horizons: list[int]
    suites: dict[str, Perturbation]  # in table order
    drops: dict[str, dict[str, dict[int, Drop]]]  # suite -> model -> horizon
    families: dict[str, dict[str, dict[int, Drop]]]  # family -> model -> horizon, pooled pairs
    pair: tuple[str, str] | None
    diffs: dict[str, dict[int, DropDiff]]  # suite or "family:<f>" -> horizon (with a pair)
    warnings: list[str]
    spec: InferenceSpec  # its resamples, level and seed; the bootstrap is always over base tasks


Pair = tuple[tuple[str, int], tuple[str, int]]  # ((suite, task), (base suite, base task))


def _pairs(p: Perturbation, rated: dict) -> list[Pair]:
    """The suite's (perturbed task, base task) pairs where both have a rate."""
    return [
        ((p.suite, t), (p.base, b))
        for t, b in sorted(p.task_map.items())
        if (p.suite, t) in rated and (p.base, b) in rated
    ]


def _ci(values: np.ndarray, pairs: list[Pair], spec: InferenceSpec) -> tuple[float, float]:
    """The cluster bootstrap over the pairs' base tasks (see the module docstring)."""
    rng = np.random.default_rng(spec.seed)
    return cluster_bootstrap_ci(values, [b for _, b in pairs], spec.resamples, spec.level, rng)


def _drop(pairs: list[Pair], means: dict, spec: InferenceSpec) -> Drop:
    pert = np.array([means[a] for a, _ in pairs])
    base = np.array([means[b] for _, b in pairs])
    low, high = _ci(base - pert, pairs, spec)
    n_base = len({b for _, b in pairs})
    return Drop(float(pert.mean()), float(base.mean()), float((base - pert).mean()), low, high, len(pairs), n_base)


def _diff(pairs: list[Pair], means_b: dict, means_c: dict, spec: InferenceSpec) -> DropDiff:
    drop_b = np.array([means_b[b] - means_b[a] for a, b in pairs])
    drop_c = np.array([means_c[b] - means_c[a] for a, b in pairs])
    low, high = _ci(drop_c - drop_b, pairs, spec)
    return DropDiff(float((drop_c - drop_b).mean()), low, high, len(pairs), len({b for _, b in pairs}))


def robustness(
    rates: list[TaskRate],
    perturbations: Iterable[Perturbation],
    spec: InferenceSpec = InferenceSpec(),
    *,
    models: list[str] | None = None,
    pair: tuple[str, str] | None = None,
    asked_horizons: list[int] | None = None,
) -> Robustness:
    """Each perturbed suite against its base suite, per model and horizon (see the module docstring);
    `asked_horizons` (what the rates were selected by) absent from the rates are named in a warning."""
    spec.check()
    means = task_means(rates)  # (model, horizon) -> (suite, task) -> rate over seeds
    present_models = {r.model for r in rates}
    order = [m for m in (models or []) if m in present_models] + sorted(present_models - set(models or []))
    horizons = sorted({r.horizon for r in rates})
    stored = {r.suite for r in rates}
    warnings = absent_horizons(asked_horizons, rates)
    suites: dict[str, Perturbation] = {}
    for p in perturbations:
        if p.suite not in stored:
            continue
        if p.base not in stored:
            warnings.append(f"{p.suite}: no rollouts of its base suite {p.base}, left out")
            continue
        tasks = sorted({r.task_id for r in rates if r.suite == p.suite})
        unmapped = [t for t in tasks if t not in p.task_map]
        if unmapped:
            warnings.append(
                f"{p.suite}: task(s) {', '.join(map(str, unmapped))} map to no {p.base} task, "
                "left out of the paired comparison"
            )
        suites[p.suite] = p
    if not suites:
        raise UserError(
            "no perturbed suite with rollouts of its base suite in the selection "
            f"({param('suites')} must include both, e.g. all,pro:all)"
        )
    if pair is not None and not set(pair) <= present_models:
        absent = [m for m in pair if m not in present_models]
        raise UserError(f"drop difference needs {' and '.join(absent)}, not in the selected data")

    drops: dict = {}
    family_pairs: dict[tuple, list[Pair]] = {}
    for s, p in suites.items():
        for m in order:
            for h in horizons:
                cell = means.get((m, h), {})
                pairs = _pairs(p, cell)
                if pairs:
                    drops.setdefault(s, {}).setdefault(m, {})[h] = _drop(pairs, cell, spec)
                    family_pairs.setdefault((p.family, m, h), []).extend(pairs)
    families: dict = {}
    for (f, m, h), pairs in family_pairs.items():
        families.setdefault(f, {}).setdefault(m, {})[h] = _drop(pairs, means[(m, h)], spec)

    diffs: dict = {}
    if pair is not None:
        by_family: dict[tuple, list[Pair]] = {}
        for s, p in suites.items():
            for h in horizons:
                mb, mc = means.get((pair[0], h), {}), means.get((pair[1], h), {})
                pairs = [x for x in _pairs(p, mb) if x[0] in mc and x[1] in mc]
                if pairs:
                    diffs.setdefault(s, {})[h] = _diff(pairs, mb, mc, spec)
                    by_family.setdefault((p.family, h), []).extend(pairs)
        for (f, h), pairs in by_family.items():
            diffs.setdefault(f"family:{f}", {})[h] = _diff(pairs, means[(pair[0], h)], means[(pair[1], h)], spec)
    return Robustness(order, horizons, suites, drops, families, pair, diffs, warnings, spec)


def to_json(rob: Robustness) -> dict:
    """`"robustness": {suite: {"base", "family", model: {N: {rate, base_rate, drop, ci_low, ci_high, n_tasks,
    n_base_tasks}}}}`,
    plus, with a pair, `"drop_difference"` per suite, and `"robustness_families"` with the pooled rows."""

    def cells(by_model: dict) -> dict:
        return {m: {str(h): d.__dict__.copy() for h, d in by_h.items()} for m, by_h in by_model.items()}

    suites = {}
    for s, p in rob.suites.items():
        entry = {"base": p.base, "family": p.family, **cells(rob.drops.get(s, {}))}
        if rob.pair is not None and s in rob.diffs:
            entry["drop_difference"] = {
                "baseline": rob.pair[0],
                "candidate": rob.pair[1],
                **{str(h): d.__dict__.copy() for h, d in rob.diffs[s].items()},
            }
        suites[s] = entry
    families = {}
    for f, by_model in rob.families.items():
        entry = cells(by_model)
        if rob.pair is not None and f"family:{f}" in rob.diffs:
            entry["drop_difference"] = {
                "baseline": rob.pair[0],
                "candidate": rob.pair[1],
                **{str(h): d.__dict__.copy() for h, d in rob.diffs[f"family:{f}"].items()},
            }
        families[f] = entry
    return {
        "models": rob.models,
        "horizons": rob.horizons,
        "level": rob.spec.level,
        "robustness": suites,
        "robustness_families": families,
        "warnings": rob.warnings,
    }


def registry_perturbations(suites: Iterable[str]) -> list[Perturbation]:
    """The perturbed suites among these, with base suite, family and task mapping from the registry."""
    from ..libero.suites import base_task_map, known_suite, suite_info

    out = []
    for s in suites:
        info = suite_info(s) if known_suite(s) else None
        if info is not None and info.perturbed:
            out.append(Perturbation(s, info.base, info.family, base_task_map(s)))
    return out
