"""Which stored rollouts a table or figure covers: a selection by model, suite, horizon, and the slice of
inference delay and execution mode, checked against the database (an unknown name is an error, not an empty
table)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from ..errors import UserError
from ..results.records import RolloutRecord
from .robustness import Robustness, registry_perturbations, robustness
from .spec import InferenceSpec
from .stats import Summary, summarize, task_rates

# The slice a table covers unless asked for another: synchronous execution, no delay (issue 21).
DEFAULT_DELAYS: tuple[int, ...] = (0,)
DEFAULT_EXECUTIONS: tuple[str, ...] = ("sync",)


@dataclass(frozen=True)
class Selection:
    """Which stored rollouts: these models (also the column order), suites, horizons, protocol, inference
    delays and execution modes. None selects everything, except for suites: the paper's four base suites, as
    its tables mean. The slice is sync at d = 0 unless asked (DEFAULT_DELAYS, DEFAULT_EXECUTIONS): the
    robot waits for every chunk, as every table before delays were measured meant."""

    models: list[str] | None = None
    suites: list[str] | None = None
    horizons: list[int] | None = None
    protocol: int | None = None
    delays: Sequence[int] | None = DEFAULT_DELAYS
    executions: Sequence[str] | None = DEFAULT_EXECUTIONS

    def default_slice(self) -> bool:
        """Sync at d = 0 only, as unasked."""
        pairs = ((self.delays, DEFAULT_DELAYS), (self.executions, DEFAULT_EXECUTIONS))
        return all(given is not None and tuple(given) == default for given, default in pairs)

    def slice(self) -> dict:
        """The Store.records filters of the delay and execution slice."""
        return {
            "delays": None if self.delays is None else list(self.delays),
            "executions": None if self.executions is None else list(self.executions),
        }


def select_records(db, selection: Selection = Selection()) -> tuple[list[RolloutRecord], list[str]]:
    """The rollouts of `selection` in the database `db` (as Store takes it), and the stored suites that
    the default leaves out. UserError if a model is unknown, nothing matches, or the rollouts come from
    protocols that differ (Store.poolable_records)."""
    from ..libero.suites import BASE_SUITES
    from ..results.store import Store

    models, suites, horizons, protocol = selection.models, selection.suites, selection.horizons, selection.protocol
    with Store(db, read_only=True) as store:
        others = [] if suites is not None else [s for s in store.suites() if s not in BASE_SUITES]
        if models:
            known = {run.label for run in store.runs()}
            bad = [m for m in models if m not in known]
            if bad:
                raise UserError(f"unknown model(s) {', '.join(bad)} (known: {', '.join(sorted(known)) or 'none'})")
        records = store.poolable_records(
            protocol,
            models=models,
            suites=list(BASE_SUITES) if suites is None else suites,
            horizons=horizons,
            **selection.slice(),
        )
    if not records:
        raise UserError(
            "no rollouts match the selection"
            if models or suites or horizons or protocol is not None or not selection.default_slice()
            else f"no rollouts of the four base suites in {store.url}"
        )
    return records, others


def summarize_selection(
    db,
    selection: Selection = Selection(),
    spec: InferenceSpec = InferenceSpec(),
    *,
    pair: tuple[str, str] | None = None,
    interaction_at: tuple[int, int] | None = None,
    by_suite: bool = False,
    per_task: bool = False,
) -> tuple[Summary, list[str]]:
    """stats.summarize of the selection, and the suites left out (select_records); the keywords are
    summarize's."""
    records, others = select_records(db, selection)
    summary = summarize(
        records,
        spec,
        models=selection.models,
        pair=pair,
        interaction_at=interaction_at,
        by_suite=by_suite,
        per_task=per_task,
        asked_horizons=selection.horizons,
    )
    return summary, others


def robustness_selection(
    db, selection: Selection, spec: InferenceSpec = InferenceSpec(), pair: tuple[str, str] | None = None
) -> Robustness:
    """analysis.robustness of the selection's perturbed suites against their base suites, whose rollouts
    are loaded whether selected or not; `pair` (baseline, candidate) is compared where both models are in
    the selection. `selection.suites` None: every stored suite."""
    from ..results.store import Store

    with Store(db, read_only=True) as store:
        stored = set(store.suites())
        wanted = [s for s in (selection.suites or sorted(stored)) if s in stored]
        # A perturbed suite needs its base suite's rollouts, selected or not.
        perturbations = registry_perturbations(wanted)
        wanted = list(dict.fromkeys(wanted + [p.base for p in perturbations if p.base in stored]))
        records = (
            store.poolable_records(
                selection.protocol,
                models=selection.models,
                suites=wanted,
                horizons=selection.horizons,
                **selection.slice(),
            )
            if wanted
            else []
        )
    if not records:
        raise UserError(f"no rollouts of the selected suites in {store.url}")
    rates = task_rates(records)
    present = {r.model for r in rates}
    return robustness(
        rates,
        perturbations,
        spec,
        models=selection.models,
        pair=pair if pair is not None and set(pair) <= present else None,
        asked_horizons=selection.horizons,
    )
