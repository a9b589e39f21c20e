"""Make smolmamba_cli/evaluation/reference_poses.json: every task of the four LIBERO suites, init
states 0-9, settled under the installed stack (which must be the pinned one), every movable object's pose.

Resumes: tasks already in the output file are kept. Took 66 min on 2 shared CPU cores.
    python scripts/make_reference_poses.py [--out PATH] [--allow-unpinned]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from smolmamba_cli.evaluation import sim_check, stack
from smolmamba_cli.fileio import atomic_text


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=sim_check.REFERENCE_PATH)
    ap.add_argument("--allow-unpinned", action="store_true", help="write it even off the pinned stack")
    args = ap.parse_args()
    found = stack.versions()
    if (bad := stack.mismatches(found)) and not args.allow_unpinned:
        sys.exit(f"not the pinned stack: {bad}")
    done: dict = {}
    if args.out.exists():
        doc = json.loads(args.out.read_text())
        if doc.get("stack") == found:
            done = sim_check.from_json(doc["scenes"])
    start = time.monotonic()
    for n, (task, ks) in enumerate(sim_check.scenes_to_settle(full=True), 1):
        if task.task_id in done.get(task.suite, {}):
            continue
        measured = sim_check.measure([(task, ks)])
        done.setdefault(task.suite, {}).update(measured[task.suite])
        with atomic_text(args.out) as f:  # after every task, so that a stopped run resumes
            json.dump(sim_check.reference_document(done, found), f, indent=1, sort_keys=True)
            f.write("\n")
        print(f"{n:2d}/40 {task.suite} task {task.task_id}: {time.monotonic() - start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
