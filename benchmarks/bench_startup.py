"""Wall time of whole reading commands on the paper-sized database, against starting Python itself.

    python benchmarks/bench_startup.py [--repeats 7]

`smva stats --paired` (tables) and `smva stats --paired --json` on a copy of results.db.example (7,200
rollouts), each a fresh process as a user runs it, against `python -c pass` measured in the same run.
Medians over the repeats, after one warm-up run of each. Target: the command under 0.4 s (here). Each
process's CPU time (user + system) is printed beside its wall time: on a box shared with other jobs the
wall time grows with the load, the CPU time much less.
"""

import argparse
import os
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 0.4


def run(args: list[str], env: dict) -> tuple[float, float]:
    """(wall, CPU) seconds of one process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, env=env)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "results.db"
        shutil.copyfile(ROOT / "results.db.example", db)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        env.pop("PYTHONDONTWRITEBYTECODE", None)  # a user's first run writes the bytecode cache: so does the warm-up
        smva = [sys.executable, "-m", "smolmamba_cli", "stats", "--paired", "--db", str(db)]
        commands = {
            "python -c pass": [sys.executable, "-c", "pass"],
            "smva stats --paired": smva,
            "smva stats --paired --json": [*smva, "--json"],
        }
        times = {name: [] for name in commands}
        for cmd in commands.values():
            run(cmd, env)  # warm-up: file caches, .pyc
        for _ in range(args.repeats):  # interleaved, so that a burst of load hits every command alike
            for name, cmd in commands.items():
                times[name].append(run(cmd, env))
    base = statistics.median(w for w, _ in times["python -c pass"])
    print(f"whole commands, median of {args.repeats} fresh processes, {db.name} = 7,200 rollouts")
    for name, ts in times.items():
        wall, cpu = statistics.median(w for w, _ in ts), statistics.median(c for _, c in ts)
        met = "met" if wall < TARGET_S else "NOT met"
        verdict = "" if name == "python -c pass" else f"  target < {TARGET_S} s: {met}"
        print(f"  {name:<28} wall {wall:6.3f} s  cpu {cpu:6.3f} s  x{wall / base:5.1f} vs python -c pass{verdict}")


if __name__ == "__main__":
    main()
