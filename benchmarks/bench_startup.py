"""Wall time of whole reading commands on the paper-sized database, against starting Python itself.

    python benchmarks/bench_startup.py [--repeats 7]

`smva stats --paired` (tables) and `smva stats --paired --json` on a copy of results.db.example (7,200
rollouts), each a fresh process as a user runs it, against `python -c pass` measured in the same run.
Medians over the repeats, after one warm-up run of each. Target: the command under 0.4 s (here).
"""

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 0.4


def wall(args: list[str], env: dict) -> float:
    t0 = time.perf_counter()
    subprocess.run(args, check=True, stdout=subprocess.DEVNULL, env=env)
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        db = Path(tmp) / "results.db"
        shutil.copyfile(ROOT / "results.db.example", db)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
        smva = [sys.executable, "-m", "smolmamba_cli", "stats", "--paired", "--db", str(db)]
        commands = {"python -c pass": [sys.executable, "-c", "pass"],
                    "smva stats --paired": smva,
                    "smva stats --paired --json": [*smva, "--json"]}
        times = {name: [] for name in commands}
        for name, cmd in commands.items():
            wall(cmd, env)  # warm-up: file caches, .pyc
        for _ in range(args.repeats):  # interleaved, so that a burst of load hits every command alike
            for name, cmd in commands.items():
                times[name].append(wall(cmd, env))
    base = statistics.median(times["python -c pass"])
    print(f"whole commands, median of {args.repeats} (best), fresh processes, {db.name} = 7,200 rollouts")
    for name, ts in times.items():
        med = statistics.median(ts)
        verdict = "" if name == "python -c pass" else (f"  target < {TARGET_S} s: " +
                                                       ("met" if med < TARGET_S else "NOT met"))
        print(f"  {name:<28} {med:6.3f} s  (best {min(ts):6.3f})  x{med / base:5.1f} vs python -c pass{verdict}")


if __name__ == "__main__":
    main()
