"""Time `smva stats` and CSV import on the paper-sized grid (7,200 rollouts, 10,000 resamples).

    python benchmarks/bench_stats.py [--repeats 5]

Each figure has a baseline measured in the same run: for the statistics, the same paired bootstrap
as a plain Python loop; for the import, parsing the file with the csv module and nothing else.
Medians over the repeats; the rollouts are the synthetic ones of scripts/build_example_db.py.
"""

import argparse
import csv
import importlib.util
import random
import statistics
import tempfile
import time
from pathlib import Path

from smolmamba_cli.results.csvio import import_csv, read_records, write_csv
from smolmamba_cli.analysis.stats import summarize, task_means, task_rates
from smolmamba_cli.results.store import Store

ROOT = Path(__file__).resolve().parent.parent
RESAMPLES = 10_000


def load_builder():
    spec = importlib.util.spec_from_file_location("build_example_db", ROOT / "scripts" / "build_example_db.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def loop_bootstrap(records, baseline="B0", candidate="M1", resamples=RESAMPLES, level=0.95):
    """The paired CIs the obvious way: one Python loop iteration per resample and per draw."""
    means = task_means(task_rates(records))
    rng = random.Random(0)
    out = {}
    for h in sorted({r.horizon for r in records}):
        base, cand = means[(baseline, h)], means[(candidate, h)]
        diffs = [cand[t] - base[t] for t in sorted(base.keys() & cand.keys())]
        n = len(diffs)
        boot = sorted(sum(rng.choice(diffs) for _ in range(n)) / n for _ in range(resamples))
        out[h] = (boot[int((1 - level) / 2 * resamples)], boot[int((1 + level) / 2 * resamples) - 1])
    return out


def ms(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return 1e3 * (time.perf_counter() - t0)


def report(title: str, times: dict[str, list[float]], baseline: str) -> None:
    print(f"\n{title}")
    ref = statistics.median(times[baseline])
    for name, ts in times.items():
        med = statistics.median(ts)
        print(f"  {name:<44} {med:9.1f} ms  (best {min(ts):8.1f})  x{med / ref:6.2f} vs {baseline}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    builder = load_builder()
    records = builder.generate(names=builder.task_names())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        csv_path = tmp / "rollouts.csv"
        with open(csv_path, "w", encoding="utf-8", newline="") as f:
            write_csv(records, f)
        source = Store(tmp / "source.db")
        source.add_records(records)
        print(f"{len(records)} rollouts, {RESAMPLES} resamples, CSV {csv_path.stat().st_size / 1e6:.2f} MB")

        stats = {"summarize + paired bootstrap (numpy)": [], "Store.records() (read the DB)": [],
                 "paired bootstrap, pure-Python loop": []}
        imports = {"import_csv into a fresh SQLite DB": [], "  read_records (parse + validate)": [],
                   "  existing_keys (clash check)": [], "  add_records (insert)": [], "csv.DictReader parse only": []}
        for i in range(args.repeats):
            stats["summarize + paired bootstrap (numpy)"].append(
                ms(lambda: summarize(records, pair=("B0", "M1"), resamples=RESAMPLES, seed=0)))
            stats["Store.records() (read the DB)"].append(ms(source.records))
            stats["paired bootstrap, pure-Python loop"].append(ms(lambda: loop_bootstrap(records)))

            with Store(tmp / f"import{i}.db") as store:  # migrations run here, outside the timing
                imports["import_csv into a fresh SQLite DB"].append(ms(lambda: import_csv(store, csv_path)))
            with Store(tmp / f"parts{i}.db") as store:  # the same steps one by one
                imports["  read_records (parse + validate)"].append(ms(lambda: read_records(csv_path)))
                imports["  existing_keys (clash check)"].append(ms(lambda: store.existing_keys(r.key for r in records)))
                imports["  add_records (insert)"].append(ms(lambda: store.add_records(records)))
            with open(csv_path, encoding="utf-8", newline="") as f:
                imports["csv.DictReader parse only"].append(ms(lambda: list(csv.DictReader(f))))
        source.close()

    report("statistics (smva stats --paired)", stats, "paired bootstrap, pure-Python loop")
    report("CSV import (smva import csv)", imports, "csv.DictReader parse only")


if __name__ == "__main__":
    main()
