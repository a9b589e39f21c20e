"""The simulator gate of `smva eval` / `smva sweep`: the quick physics check, its verdict cached per stack.

The verdict depends only on the installed stack, the reference table, the tolerances and the rules of
sim_check.compare, so it is cached under `$SMVA_CACHE/sim-check/<fingerprint>.json` and computed once
per machine and stack (the quick check settles two scenes, about 30 s). On drift the sweep refuses to
start unless the user allows it; the verdict string goes into the evaluation protocol either way, and
says what was checked: the four base suites' bodies on free joints, whatever suites the sweep runs.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from ..errors import UserError, param
from ..fileio import atomic_text, cache_root
from ..results.protocols import SIM_CHECK_PASS
from . import sim_check, stack

PASS = SIM_CHECK_PASS  # "pass (base suites, free bodies)": drawers, doors and the robot are not compared
DRIFT_ALLOWED = "drift allowed"  # the protocol's verdict when allow_sim_drift let a drifting stack run


@dataclasses.dataclass(frozen=True)
class Verdict:
    ok: bool
    summary: str  # "" when ok; else the drifting tasks, worst object each
    fingerprint: str
    cached: bool  # read from the cache rather than measured now


def fingerprint(reference: Path, tol_mm: float, tol_deg: float) -> str:
    ref_hash = hashlib.sha256(Path(reference).read_bytes()).hexdigest()
    blob = json.dumps(
        {
            "stack": stack.versions(),
            "reference": ref_hash,
            "tol": [tol_mm, tol_deg],
            "scenes": sim_check.QUICK_SCENES,
            "compare": sim_check.COMPARE_RULES,
        },
        sort_keys=True,
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:16]


def quick_verdict(
    reference: Path | None = None, tol_mm: float = sim_check.TOL_MM, tol_deg: float = sim_check.TOL_DEG, notify=None
) -> Verdict:
    """The quick physics check's verdict for this stack (default reference: the shipped table): from the
    cache, or measured and cached; `notify(message)` is told before a measurement."""
    from .doctor import summarize

    reference = reference or sim_check.REFERENCE_PATH
    if not Path(reference).is_file():
        raise UserError(f"no reference pose table at {reference}")
    fp = fingerprint(reference, tol_mm, tol_deg)
    path = cache_root() / "sim-check" / f"{fp}.json"
    try:
        doc = json.loads(path.read_text())
        return Verdict(bool(doc["ok"]), str(doc["summary"]), fp, cached=True)
    except (OSError, ValueError, KeyError):
        pass  # not cached yet (or unreadable): measure
    if notify:
        notify(f"checking the simulator: settling {len(sim_check.QUICK_SCENES)} LIBERO scenes (once per stack)")
    ref, _ = sim_check.load_reference(reference)
    drifts = sim_check.compare(ref, sim_check.measure(sim_check.scenes_to_settle(full=False)), tol_mm, tol_deg)
    verdict = Verdict(not drifts, summarize(drifts), fp, cached=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_text(path) as f:
        json.dump({"ok": verdict.ok, "summary": verdict.summary, "versions": stack.versions()}, f, indent=1)
    return verdict


def gate(allow_sim_drift: bool, reference: Path | None = None, notify=None) -> str:
    """The protocol's sim-check verdict; UserError on drift unless `allow_sim_drift`."""
    v = quick_verdict(reference, notify=notify)
    if v.ok:
        return PASS
    if not allow_sim_drift:
        raise UserError(
            f"the simulator moves LIBERO's objects away from the reference scenes: {v.summary}. "
            "Install the pinned stack (pip install -c constraints.txt -e .; see `smva doctor`), "
            f"or pass {param('allow_sim_drift', True)} to evaluate anyway (recorded with the results)"
        )
    return f"{DRIFT_ALLOWED}: {v.summary}"
