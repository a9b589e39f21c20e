"""A sequential sweep (SweepSpec.sequential, issue 22): the grid in rounds, stopping the cells that are decided.

Round k is trial k of every checkpoint, task and horizon whose cell still runs (a cell: a horizon, or a suite
and horizon with by_suite). Before each round the runs' rollouts stored in the grid are replayed
(analysis.sequential.replay, with the trials planned) and the cells it decides run no more trials. The replay
is causal, a cell's decision at round k resting on rounds 1..k only, so the replay of the finished sweep's
rollouts decides where the sweep stopped, and a resumed sweep, which replays what is stored before each round
too, stops where an uninterrupted one does.

The design is recorded with the runs (Store.save_design): a later sweep of any of them must have the same one,
and `smva stats` knows that their rollouts were stopped early.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence

from ..errors import ParamError, UserError, param
from ..libero.suites import Task
from ..results.records import DesignRecord
from .spec import Sequential, SweepSpec

# What a resumed sweep must keep (trials too for STEP, whose policy they size; the paired test may go on).
DESIGN_KEYS = ("test", "alpha", "baseline", "candidate", "by_suite", "runs", "suites", "task_ids", "horizons")


def resolve(design: Sequential, labels: Sequence[str]) -> Sequential:
    """The design checked, its pair filled in from the checkpoints' labels (in their order) where not given."""
    from ..analysis.sequential import check

    check(design.alpha, design.test)
    models = list(dict.fromkeys(labels))
    if len(models) < 2:
        raise UserError(
            f"{param('sequential', True)} compares two models: the checkpoints are all {', '.join(models) or 'none'}"
        )
    if len(models) > 2 and (design.baseline is None or design.candidate is None):
        name = "baseline" if design.baseline is None else "candidate"
        raise ParamError(name, f"is needed: the checkpoints are of {len(models)} models ({', '.join(models)})")
    baseline = design.baseline or next(m for m in models if m != design.candidate)
    candidate = design.candidate or next(m for m in models if m != baseline)
    for name, label in (("baseline", baseline), ("candidate", candidate)):
        if label not in models:
            raise ParamError(name, f"{label} is none of the checkpoints' models ({', '.join(models)})")
    if baseline == candidate:
        raise ParamError("candidate", f"must differ from the baseline ({baseline})")
    return dataclasses.replace(design, baseline=baseline, candidate=candidate)


def design_fields(design: Sequential, spec: SweepSpec, runs: Sequence[tuple[str, int]]) -> dict:
    """The row of a resolved design (schema.SequentialDesign's columns, rounds aside) of a sweep of these runs."""
    return {
        "test": design.test,
        "alpha": design.alpha,
        "baseline": design.baseline,
        "candidate": design.candidate,
        "by_suite": design.by_suite,
        "trials": spec.trials,
        "runs": sorted([label, seed] for label, seed in runs),
        "suites": list(spec.suites),
        "task_ids": None if spec.task_ids is None else list(spec.task_ids),
        "horizons": list(spec.horizons),
    }


def _describe(d: DesignRecord) -> str:
    return f"test {d.test}, alpha {d.alpha:g}, {d.candidate} vs {d.baseline}"


def recorded(store, runs: Sequence[tuple[str, int]], fields: dict | None) -> DesignRecord | None:
    """The recorded design of a sweep of these runs with this design (None: a fixed sweep), or None if none is.

    Raises:
        UserError: one of the runs was swept with another design, or sequentially and this sweep is fixed:
            the rollouts it adds would be stopped, or not, by another rule than the recorded one.
    """
    wanted = {tuple(r) for r in runs}
    for d in store.sequential_designs():
        shared = sorted(wanted & {tuple(r) for r in d.runs})
        if not shared:
            continue
        label, seed = shared[0]
        where = f"{label} seed {seed} was swept sequentially (design {d.id}: {_describe(d)})"
        if fields is None:
            raise UserError(
                f"{where}: resume it with {param('sequential', True)} and the same design, or sweep other runs"
            )
        keys = DESIGN_KEYS + (("trials",) if d.test == "step" else ())
        differ = [k for k in keys if getattr(d, k) != fields[k]]
        if differ:
            shown = ", ".join(f"{k} {fields[k]} (recorded: {getattr(d, k)})" for k in differ)
            raise UserError(f"{where} and this sweep differs in {shown}: resume it with the recorded design")
        if fields["trials"] < d.trials:  # fewer would hide stored rounds from the replay that decided them
            raise ParamError(
                "trials",
                f"is {fields['trials']}, fewer than the {d.trials} recorded for {label} seed {seed} (design {d.id}): "
                "a sequential sweep can go on to more trials, never back",
            )
        return d
    return None


def cell(suite: str, horizon: int, by_suite: bool) -> tuple:
    """A task's cell at a horizon, as analysis.sequential.Replay keys them."""
    return (suite if by_suite else None, horizon)


def save(store, found: DesignRecord | None, fields: dict) -> DesignRecord:
    """The design of this sweep as stored: added with no round run, or the recorded one with this sweep's
    trials (a paired design may go on to more)."""
    if found is None:
        return store.save_design(**fields, rounds=0)
    return found if found.trials == fields["trials"] else store.save_design(found.id, trials=fields["trials"])


def stored_replay(store, design: DesignRecord, before: int | None = None):
    """analysis.sequential.replay of the design's rollouts stored in its grid (trials < `before` too, if given);
    None while no trial of the baseline matches one of the candidate."""
    from ..analysis.inference import matched_trials
    from ..analysis.sequential import replay

    runs, tasks = {tuple(r) for r in design.runs}, design.task_ids
    limit = design.trials if before is None else min(before, design.trials)
    pair = design.baseline, design.candidate
    records = [
        r
        # A sequential sweep runs sync at d = 0 (sweep.prepare): delayed rollouts of the runs are not its.
        for r in store.records(
            models=pair, suites=design.suites, horizons=design.horizons, delays=[0], executions=["sync"]
        )
        if (r.model, r.seed) in runs and (tasks is None or r.task_id in tasks) and r.trial < limit
    ]
    if not matched_trials(records, *pair):
        return None
    return replay(
        records, *pair, alpha=design.alpha, test=design.test, by_suite=design.by_suite, planned_trials=design.trials
    )


def planned_trials(store, baseline: str, candidate: str) -> int | None:
    """The trials planned by the recorded sequential sweeps of this pair, if they agree (replay's planned_trials:
    STEP sized its policy by them); None if no design of the pair is recorded, or two differ."""
    planned = {d.trials for d in store.sequential_designs() if (d.baseline, d.candidate) == (baseline, candidate)}
    return planned.pop() if len(planned) == 1 else None


def run_rounds(store, design: DesignRecord, tasks: Sequence[Task], todo: Sequence, execute: Callable[[list], None]):
    """Run the jobs still to do (sweep.Job, their stored trials left out) round by round, stopping each cell once
    it is decided, and record the rounds run; return the final replay (None: no matched trial)."""
    cells = {cell(t.suite, h, design.by_suite) for t in tasks for h in design.horizons}
    for k in range(design.trials):
        before = stored_replay(store, design, before=k)
        stopped = set() if before is None else set(before.decided())
        if stopped >= cells:
            break
        jobs = []
        for job in todo:
            left = tuple(
                (h, (k,)) for h, ks in job.trials if k in ks and cell(job.task.suite, h, design.by_suite) not in stopped
            )
            if left:
                jobs.append(dataclasses.replace(job, trials=left))
        if jobs:
            execute(jobs)
        if k + 1 > design.rounds:
            design = store.save_design(design.id, rounds=k + 1)
    return stored_replay(store, design)


__all__ = [
    "DESIGN_KEYS",
    "cell",
    "design_fields",
    "planned_trials",
    "recorded",
    "resolve",
    "run_rounds",
    "save",
    "stored_replay",
]
