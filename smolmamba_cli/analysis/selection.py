"""Which stored rollouts a table or figure covers: a selection by model, suite and horizon, checked
against the database (an unknown name is an error, not an empty table)."""

from __future__ import annotations

from ..errors import UserError
from ..results.records import RolloutRecord
from .stats import Summary, summarize


def select_records(
    db,
    models: list[str] | None = None,
    suites: list[str] | None = None,
    horizons: list[int] | None = None,
    protocol: int | None = None,
) -> tuple[list[RolloutRecord], list[str]]:
    """The rollouts of these models, suites, horizons and protocol in the database `db` (as Store takes
    it), and the stored suites that the default leaves out. None selects everything, except for suites:
    the paper's four base suites, as its tables mean. UserError if a model is unknown, nothing matches,
    or the rollouts come from protocols that differ (Store.poolable_records)."""
    from ..libero.suites import BASE_SUITES
    from ..results.store import Store

    with Store(db, read_only=True) as store:
        others = [] if suites is not None else [s for s in store.suites() if s not in BASE_SUITES]
        if models:
            known = {run.label for run in store.runs()}
            bad = [m for m in models if m not in known]
            if bad:
                raise UserError(f"unknown model(s) {', '.join(bad)} (known: {', '.join(sorted(known)) or 'none'})")
        records = store.poolable_records(
            protocol, models=models, suites=list(BASE_SUITES) if suites is None else suites, horizons=horizons
        )
    if not records:
        raise UserError(
            "no rollouts match the selection"
            if models or suites or horizons or protocol is not None
            else f"no rollouts of the four base suites in {store.url}"
        )
    return records, others


def summarize_selection(
    db,
    models: list[str] | None = None,
    suites: list[str] | None = None,
    horizons: list[int] | None = None,
    protocol: int | None = None,
    **kwargs,
) -> tuple[Summary, list[str]]:
    """stats.summarize of the selection (`models` also fixes the column order), and the suites left out
    (select_records). kwargs go to summarize."""
    records, others = select_records(db, models, suites, horizons, protocol)
    return summarize(records, models=models, asked_horizons=horizons, **kwargs), others
