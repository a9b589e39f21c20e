"""Time `smva stats` and CSV import on the paper-sized grid (7,200 rollouts, 10,000 resamples).

    python benchmarks/bench_stats.py [--repeats 5]

Each figure has a baseline measured in the same run: for the statistics, the same bootstraps, sign
flips and McNemar counts as plain Python loops; for the import, parsing the file with the csv module
and nothing else. Medians over the repeats; the rollouts are the synthetic ones of
scripts/build_example_db.py.
"""

import argparse
import csv
import importlib.util
import math
import random
import statistics
import tempfile
import time
from pathlib import Path

from smolmamba_cli.analysis.spec import InferenceSpec
from smolmamba_cli.analysis.stats import summarize, task_means, task_rates
from smolmamba_cli.results.csvio import import_csv, read_records, write_csv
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


def loop_full(records, baseline="B0", candidate="M1", resamples=RESAMPLES, level=0.95):
    """`smva stats --paired --bootstrap tasks+seeds` the obvious way: per resample, draw the tasks and each
    model's seeds and average in Python, for every horizon and the interaction; sign flips one by one;
    McNemar's trial pairs and binomial tail in a loop."""
    rates = {(r.model, r.horizon, r.task, r.seed): r.rate for r in task_rates(records)}
    tasks = sorted({k[2] for k in rates})
    horizons = sorted({k[1] for k in rates})
    seeds = {m: sorted({k[3] for k in rates if k[0] == m}) for m in (baseline, candidate)}
    rng = random.Random(0)

    def task_value(model, weights, task, drawn):
        return sum(w * sum(rates[(model, h, task, s)] for s in drawn) / len(drawn) for h, w in weights.items())

    def two_level(weights):
        boot = []
        for _ in range(resamples):
            drawn = {m: [rng.choice(seeds[m]) for _ in seeds[m]] for m in seeds}
            picked = [rng.choice(tasks) for _ in tasks]
            boot.append(
                sum(
                    task_value(candidate, weights, t, drawn[candidate])
                    - task_value(baseline, weights, t, drawn[baseline])
                    for t in picked
                )
                / len(picked)
            )
        boot.sort()
        return boot[int((1 - level) / 2 * resamples)], boot[int((1 + level) / 2 * resamples) - 1]

    out = {h: two_level({h: 1.0}) for h in horizons}
    weights = {horizons[0]: 1.0, horizons[-1]: -1.0}
    out["interaction"] = two_level(weights)
    d = [
        task_value(candidate, weights, t, seeds[candidate]) - task_value(baseline, weights, t, seeds[baseline])
        for t in tasks
    ]
    observed = abs(sum(d))
    hits = sum(abs(sum(v if rng.random() < 0.5 else -v for v in d)) >= observed for _ in range(resamples))
    out["p"] = (hits + 1) / (resamples + 1)
    outcome = {(r.model, r.seed, r.suite, r.task_id, r.horizon, r.trial): r.success for r in records}
    rank = {m: {s: i for i, s in enumerate(seeds[m])} for m in seeds}
    counts = {h: [0, 0] for h in horizons}
    cand = {(rank[candidate][k[1]], *k[2:]): v for k, v in outcome.items() if k[0] == candidate}
    for k, ok in outcome.items():
        if k[0] == baseline and (other := cand.get((rank[baseline][k[1]], *k[2:]))) is not None:
            counts[k[4]][0] += ok and not other
            counts[k[4]][1] += other and not ok
    out["mcnemar"] = {
        h: min(1.0, 2 * sum(math.comb(b + c, i) for i in range(min(b, c) + 1)) / 2 ** (b + c))
        for h, (b, c) in counts.items()
    }
    return out


def ms(fn) -> tuple[float, float]:
    """Wall and CPU milliseconds of one call (CPU time is what a busy shared machine does not inflate)."""
    t0, c0 = time.perf_counter(), time.process_time()
    fn()
    return 1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0)


def report(title: str, times: dict[str, list[tuple[float, float]]], baseline: str) -> None:
    print(f"\n{title}")
    ref = statistics.median(cpu for _, cpu in times[baseline])
    for name, ts in times.items():
        wall, cpu = (statistics.median(t[i] for t in ts) for i in (0, 1))
        print(
            f"  {name:<44} {wall:9.1f} ms wall (best {min(t[0] for t in ts):8.1f}), {cpu:8.1f} ms cpu  "
            f"x{cpu / ref:6.2f} vs {baseline}"
        )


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

        full, plain = "--paired, interaction, tasks+seeds (numpy)", "  the same, pure-Python loops"
        stats = {
            "summarize + paired bootstrap (numpy)": [],
            "Store.records() (read the DB)": [],
            "paired bootstrap, pure-Python loop": [],
            full: [],
            plain: [],
        }
        imports = {
            "import_csv into a fresh SQLite DB": [],
            "  read_records (parse + validate)": [],
            "  existing_keys (clash check)": [],
            "  add_records (insert)": [],
            "csv.DictReader parse only": [],
        }
        for i in range(args.repeats):
            stats["summarize + paired bootstrap (numpy)"].append(
                ms(lambda: summarize(records, InferenceSpec(resamples=RESAMPLES), pair=("B0", "M1")))
            )
            stats["Store.records() (read the DB)"].append(ms(source.records))
            stats["paired bootstrap, pure-Python loop"].append(ms(lambda: loop_bootstrap(records)))
            stats[full].append(
                ms(lambda: summarize(records, InferenceSpec(RESAMPLES, bootstrap="tasks+seeds"), pair=("B0", "M1")))
            )
            stats[plain].append(ms(lambda: loop_full(records)))

            with Store(tmp / f"import{i}.db") as store:  # migrations run here, outside the timing
                imports["import_csv into a fresh SQLite DB"].append(ms(lambda: import_csv(store, csv_path)))
            with Store(tmp / f"parts{i}.db") as store:  # the same steps one by one
                imports["  read_records (parse + validate)"].append(ms(lambda: read_records(csv_path)))
                imports["  existing_keys (clash check)"].append(ms(lambda: store.existing_keys(r.key for r in records)))
                imports["  add_records (insert)"].append(ms(lambda: store.add_records(records)))
            with open(csv_path, encoding="utf-8", newline="") as f:
                imports["csv.DictReader parse only"].append(ms(lambda: list(csv.DictReader(f))))
        source.close()

    report(
        "statistics (smva stats --paired; with the interaction, McNemar and rate intervals)",
        stats,
        "paired bootstrap, pure-Python loop",
    )
    report("the whole --paired --bootstrap tasks+seeds", {k: stats[k] for k in (full, plain)}, plain)
    report("CSV import (smva import csv)", imports, "csv.DictReader parse only")


if __name__ == "__main__":
    main()
