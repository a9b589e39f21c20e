"""Several processes writing rollouts into one SQLite file at once: all succeed, nothing lost."""

import subprocess
import sys

from smolmamba_cli.results.store import Store

WRITER = """
import sys
from smolmamba_cli.results.store import Store
db, worker, n = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
store = Store(db)                      # every writer also races to create and migrate the file
run = store.ensure_run("B0", 0)        # ... and to create the same run
for trial in range(n):
    assert store.add_rollout(run.id, suite="libero_10", task_id=worker, horizon=1, trial=trial,
                             success=trial % 2 == 0)
    store.add_rollout(run.id, suite="libero_10", task_id=99, horizon=1, trial=trial, success=True)  # contended key
"""


def test_concurrent_writers_lose_nothing(tmp_path):
    db, workers, n = str(tmp_path / "shared.db"), 6, 40
    procs = [
        subprocess.Popen([sys.executable, "-c", WRITER, db, str(w), str(n)], stderr=subprocess.PIPE, text=True)
        for w in range(workers)
    ]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    with Store(db) as store:
        recs, runs = store.records(), store.runs()
    assert len(recs) == workers * n + n  # every worker's own rows, and each contended key exactly once
    assert len({r.key for r in recs}) == len(recs)
    assert sum(r.task_id == 99 for r in recs) == n
    assert len(runs) == 1
