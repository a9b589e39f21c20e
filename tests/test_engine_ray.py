"""smva sweep --engine ray (issue 24) on a local Ray cluster of 2 CPUs: a Ray sweep stores what a local one
stores (outcomes, steps, and the actions its envs were given); a killed env actor's batch is handed out again
and the sweep ends with every key stored once; without Ray, or without a cluster at the address, the sweep
stops at once with one line.

The simulator and the policy are faked in the actors too (helpers.fake_ray, their worker setup hook); the
grid, the store, the noise and the engine are the real ones.
"""

import os
import sys
import threading
import time
from pathlib import Path

import pytest
from helpers import fake_ray

from smolmamba_cli.errors import UserError
from smolmamba_cli.evaluation import engine_ray, sweep
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.results.store import Store

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow  # a Ray cluster and its actors start in seconds to a minute on a busy box

SUITE, TRIALS, MAX_STEPS = "libero_goal", 3, 6
TESTS = Path(__file__).resolve().parent


def spec(checkpoints, **how) -> SweepSpec:
    return SweepSpec(
        checkpoints=checkpoints,
        suites=[SUITE],
        task_ids=(0, 1),
        horizons=(1, 3),
        trials=TRIALS,
        max_steps=MAX_STEPS,
        noise_seed=3,
        device="cpu",
        **how,
    )


def rows(store) -> dict:
    return {
        (r.model, r.task_id, r.horizon, r.trial): (r.success, r.steps, r.policy_calls, r.error) for r in store.records()
    }


def test_without_ray_or_a_cluster_the_sweep_stops_at_once(tiny_b0_m1, monkeypatch):
    if ray.is_initialized():
        pytest.skip("a Ray connection is already open in this process")
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray fails: the extra is not installed
    with pytest.raises(
        UserError, match=r"^engine=ray needs Ray, an optional extra: pip install 'smolmamba-cli\[ray\]'$"
    ):
        sweep.prepare(spec(tiny_b0_m1, engine="ray"))
    monkeypatch.setitem(sys.modules, "ray", ray)
    with pytest.raises(UserError, match=r"^ray_address 127\.0\.0\.1:9: no Ray cluster answers there \(.*\)$"):
        sweep.prepare(spec(tiny_b0_m1, engine="ray", ray_address="127.0.0.1:9"))
    with pytest.raises(UserError, match="^ray_address goes with engine=ray$"):
        sweep.prepare(spec(tiny_b0_m1, ray_address="127.0.0.1:9"))
    with pytest.raises(UserError, match="expected HOST:PORT"):
        engine_ray.check("somewhere")
    assert not ray.is_initialized()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A local Ray of 2 CPUs whose worker processes fake the simulator and the policy; the envs' log dir."""
    root = tmp_path_factory.mktemp("fake-envs")
    saved = {k: os.environ.get(k) for k in (fake_ray.DIR, "PYTHONPATH")}
    os.environ[fake_ray.DIR] = str(root)  # the workers inherit the environment of ray.init
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS), saved["PYTHONPATH"]]))
    ray.init(
        num_cpus=2,
        include_dashboard=False,
        log_to_driver=False,
        runtime_env={"worker_process_setup_hook": "helpers.fake_ray.install"},
    )
    yield root
    ray.shutdown()
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def clear(root: Path) -> None:
    for path in root.glob("*.jsonl"):
        path.unlink()


def test_a_ray_sweep_stores_what_a_local_sweep_stores(tiny_b0_m1, cluster, monkeypatch, tmp_path):
    with monkeypatch.context() as m:
        fake_ray.install(m.setattr)
        clear(cluster)
        with Store(tmp_path / "local.db") as store:
            sweep.run_sweep(store, spec(tiny_b0_m1), env_pool=fake_ray.LoggedPool())
            local = rows(store)
        local_episodes = fake_ray.episodes(cluster)
    clear(cluster)
    with Store(tmp_path / "ray.db") as store:
        # 3 workers on 2 CPUs: 2 actors (a third would hold a batch it never runs)
        summary = sweep.run_sweep(store, spec(tiny_b0_m1, engine="ray", workers=3))
        assert rows(store) == local
    assert (summary.ran, summary.stored) == (len(local), len(local)) == (2 * 2 * 2 * TRIALS,) * 2
    assert {success for success, *_ in local.values()} == {True, False}  # outcomes follow the actions
    assert fake_ray.episodes(cluster) == local_episodes and sum(local_episodes.values()) == len(local)
    assert len({pid.name for pid in cluster.glob("*.jsonl")}) == 2  # two actors ran it
    assert ray.util.list_named_actors() == []  # the sweep ended its actors


def test_a_killed_env_actor_loses_no_rollout_and_stores_none_twice(tiny_b0_m1, cluster, tmp_path):
    clear(cluster)
    hold = cluster / "hold"
    hold.touch()  # every env waits at its first step: both actors are in the middle of a batch
    done = {}

    def sweep_in_background():
        try:
            with Store(tmp_path / "r.db") as store:
                done["summary"] = sweep.run_sweep(store, spec(tiny_b0_m1, engine="ray", workers=2))
        except BaseException as exc:  # noqa: BLE001 - the test raises it
            done["error"] = exc

    thread = threading.Thread(target=sweep_in_background)
    thread.start()
    try:
        deadline = time.time() + 240
        while len(list(cluster.glob("*.jsonl"))) < 2 and time.time() < deadline:  # both actors reset their envs
            time.sleep(0.2)
        names = ray.util.list_named_actors()
        assert len(names) == 2 and len(list(cluster.glob("*.jsonl"))) == 2
        for name in names:
            ray.kill(ray.get_actor(name))
    finally:
        hold.unlink()
        thread.join(timeout=600)
    assert "error" not in done, done.get("error")
    with Store(tmp_path / "r.db") as store:
        records = store.records()
    grid = {(m, t, h, k) for m in ("B0", "M1") for t in (0, 1) for h in (1, 3) for k in range(TRIALS)}
    assert len(records) == len(grid) and {(r.model, r.task_id, r.horizon, r.trial) for r in records} == grid
    assert done["summary"].ran == done["summary"].stored == len(grid)
    assert sum(fake_ray.episodes(cluster).values()) == len(grid) + 2 * TRIALS  # the two lost batches ran again
    # A rerun finds everything stored: nothing is handed out.
    with Store(tmp_path / "r.db") as store:
        again = sweep.run_sweep(store, spec(tiny_b0_m1, engine="ray", workers=2))
    assert (again.skipped, again.ran) == (len(grid), 0)
