"""`smva doctor --benchmark metaworld`: is this machine's Meta-World the one the study's results came from?

Three checks, each ok / fail (evaluation.doctor's Check and report):
- versions: metaworld, MuJoCo and lerobot are the releases of stack.METAWORLD_PINNED;
- rendering: headless MuJoCo, as for LIBERO (doctor.check_rendering);
- experts: each task's scripted expert succeeds from the scene of seed 0 within lerobot-eval's 500 steps
  (rendering skipped: physics and success do not depend on it), as on the reference stack
  (metaworld_experts.json). An expert that fails where it succeeded there means the simulator moved:
  the failing tasks are named.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from . import doctor, stack

CHECKS = ("versions", "rendering", "experts")
SEED = 0
# Steps each expert took at SEED on the pinned stack: the `experts` check's data of `smva doctor --benchmark
# metaworld --json` there, all 50 tasks (soccer and stick-pull's experts fail at seed 0 in metaworld 3.0.0).
REFERENCE_PATH = Path(__file__).with_name("metaworld_experts.json")


def installed() -> dict[str, str | None]:
    from ..benchmarks import simulator_versions

    return {**stack.versions(), **simulator_versions(["metaworld_mt50"])}


def check_versions(found: dict[str, str | None] | None = None) -> doctor.Check:
    return doctor.check_versions(installed() if found is None else found, stack.METAWORLD_PINNED)


def expert_steps(task) -> int | None:
    """The steps the task's expert takes to succeed from seed 0's scene, None if it does not in 500."""
    from ..benchmarks import camera_renders, make_env
    from ..data.metaworld_demos import expert_episode
    from ..metaworld.suites import MAX_STEPS

    env = make_env(task, None)
    try:
        with camera_renders(False):
            frames, success = expert_episode(env, task, SEED, MAX_STEPS, None)
    finally:
        env.close()
    return len(frames) if success else None


def load_reference(path: Path = REFERENCE_PATH) -> dict[str, int | None]:
    """The reference steps per task name (None: the expert fails there too)."""
    return json.loads(path.read_text(encoding="utf-8"))["steps"]


def check_experts(tasks, progress=None, reference: dict[str, int | None] | None = None) -> doctor.Check:
    """fail: an expert that succeeds on the reference stack fails here; warn: the same successes in other step
    counts (the physics moved), or experts that fail on the reference stack too (named, as known)."""
    reference = load_reference() if reference is None else reference
    steps = {}
    for task in tasks:
        steps[task.name] = expert_steps(task)
        if progress is not None:
            progress(task)
    failed = [name for name, n in steps.items() if n is None and reference.get(name) is not None]
    known = [name for name, n in steps.items() if n is None and reference.get(name) is None]
    moved = [name for name, n in steps.items() if n is not None and n != reference.get(name)]
    data = {"seed": SEED, "steps": steps, "reference": {name: reference.get(name) for name in steps}}
    if failed:
        detail = f"the scripted expert fails at seed {SEED} on {len(failed)}: {', '.join(failed)}"
        return doctor.Check("experts", "fail", detail, data)
    parts = [f"the scripted expert succeeds on {len(steps) - len(known)} of {len(steps)} task(s) at seed {SEED}"]
    if known:
        parts.append(f"fails as on the reference stack on {', '.join(known)}")
    if moved:
        parts.append(f"other step counts than the reference on {', '.join(moved)}")
    return doctor.Check("experts", "warn" if moved else "ok", "; ".join(parts), data)


def run(tasks, progress=None, only: tuple[str, ...] = CHECKS) -> dict:
    """The checks named in `only` over `tasks` (metaworld.suites Tasks); doctor.run's report."""
    from ..errors import UserError

    unknown = sorted(set(only) - set(CHECKS))
    if unknown:
        raise UserError(f"unknown check(s) {', '.join(unknown)} (choose from {', '.join(CHECKS)})")
    fns = {
        "versions": check_versions,
        "rendering": doctor.check_rendering,
        "experts": lambda: check_experts(tasks, progress),
    }
    return doctor.report({name: fns[name] for name in CHECKS if name in only}, "metaworld", time.monotonic())
