"""smva sweep --engine ray (issue 24) on a local Ray cluster of 2 CPUs: a Ray sweep stores what a local one
stores (outcomes, steps, and the actions its envs were given), under both batchings, in rounds (--sequential)
and in shards; a killed env actor's batch is handed out again and the sweep ends with every key stored once;
a sweep stopped by Ctrl-C ends its actors at once, keeps the batches that had ended, and its rerun stores
exactly the rest; without Ray, or without a cluster at the address, the sweep stops at once with one line.

The simulator and the policy are faked in the actors too (helpers.fake_ray, their worker setup hook); the
grid, the store, the noise and the engine are the real ones. What a real cluster cannot be made to do on cue
(a batch that never ends, a Ctrl-C while another batch has ended) runs on helpers.fake_ray.FakeRay.
"""

import dataclasses
import os
import signal
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
import torch
from helpers import fake_ray

from smolmamba_cli.errors import UserError
from smolmamba_cli.evaluation import engine_ray, sweep
from smolmamba_cli.evaluation.spec import Sequential, SweepSpec
from smolmamba_cli.results.store import Store

ray = pytest.importorskip("ray")
pytestmark = pytest.mark.slow  # a Ray cluster and its actors start in seconds to a minute on a busy box

SUITE, TRIALS, MAX_STEPS = "libero_goal", 3, 6
SMALL = {"task_ids": (0,), "trials": 2}  # the grid of the tests of resume, shards, batchings and rounds: 8 rollouts
TESTS = Path(__file__).resolve().parent


def spec(checkpoints, task_ids=(0, 1), trials=TRIALS, **how) -> SweepSpec:
    return SweepSpec(
        checkpoints=checkpoints,
        suites=[SUITE],
        task_ids=task_ids,
        horizons=(1, 3),
        trials=trials,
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


def local_run(monkeypatch, root: Path, path: Path, grid: SweepSpec) -> tuple[dict, Counter, sweep.SweepSummary]:
    """The rows, the episodes (helpers.fake_ray.episodes) and the summary of a local sweep of `grid`, run in
    this process on the fake envs and policies, into a store of its own at `path`."""
    with monkeypatch.context() as m:
        fake_ray.install(m.setattr)
        clear(root)
        with Store(path) as store:
            summary = sweep.run_sweep(store, grid, env_pool=fake_ray.LoggedPool())
            return rows(store), fake_ray.episodes(root), summary


@pytest.fixture
def one_thread():
    """torch on one thread, as in an env actor (EnvActor sets it), put back after."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_a_ray_sweep_stores_what_a_local_sweep_stores(tiny_b0_m1, cluster, monkeypatch, tmp_path):
    local, local_episodes, _ = local_run(monkeypatch, cluster, tmp_path / "local.db", spec(tiny_b0_m1))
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


def no_actors_left(seconds=30.0) -> bool:
    """Whether every named actor is gone within `seconds` (ray.kill returns before the actor is gone)."""
    deadline = time.time() + seconds
    while ray.util.list_named_actors() and time.time() < deadline:
        time.sleep(0.2)
    return ray.util.list_named_actors() == []


def test_a_ray_sweep_stopped_by_ctrl_c_ends_its_actors_at_once_and_its_rerun_stores_exactly_the_rest(
    tiny_b0_m1, cluster, monkeypatch, tmp_path
):
    """At the first stored record every env starts waiting at its next step, and Ctrl-C comes 3 s later: the
    actors are in the middle of a batch, which closing them would wait for."""
    grid = spec(tiny_b0_m1, **SMALL)
    local, local_episodes, _ = local_run(monkeypatch, cluster, tmp_path / "local.db", grid)
    clear(cluster)
    hold, sent = cluster / "hold", []

    def ctrl_c() -> None:
        sent.append(time.time())
        os.kill(os.getpid(), signal.SIGINT)

    def hold_then_ctrl_c(record, stored) -> None:
        if not hold.exists():
            hold.touch()
            threading.Timer(3.0, ctrl_c).start()

    release = threading.Timer(90.0, hold.unlink, kwargs={"missing_ok": True})  # a hung stop fails, not hangs
    release.start()
    try:
        with Store(tmp_path / "r.db") as store:
            with pytest.raises(KeyboardInterrupt):
                sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=2), on_rollout=hold_then_ctrl_c)
            stopped = time.time() - sent[0]
            first = rows(store)
        assert stopped < 30, f"the sweep took {stopped:.0f} s to stop after Ctrl-C"
        assert no_actors_left()
    finally:
        release.cancel()
        hold.unlink(missing_ok=True)
    assert 0 < len(first) < len(local) and all(local[key] == row for key, row in first.items())
    clear(cluster)
    with Store(tmp_path / "r.db") as store:
        again = sweep.run_sweep(store, dataclasses.replace(grid, engine="ray"))  # one actor: a lighter rerun
        assert rows(store) == local
    assert (again.skipped, again.ran, again.stored) == (len(first), len(local) - len(first), len(local) - len(first))
    rerun = fake_ray.episodes(cluster)
    assert sum(rerun.values()) == again.ran and not rerun - local_episodes  # the missing ones, as run locally


@pytest.mark.parametrize("where", ["waiting", "storing"])
def test_ctrl_c_keeps_the_batches_that_had_ended_and_ends_a_busy_actor_without_waiting(
    where, tiny_b0_m1, one_thread, monkeypatch, tmp_path
):
    """On a FakeRay: M1's first batch never ends. Ctrl-C comes while the driver waits for it, B0's second
    batch having ended, not yet fetched ('waiting'), or while the driver stores the first record of B0's first
    batch ('storing'). Either way both of B0's batches are stored, whole, the busy actor is ended without a
    wait for it (real Ray would wait forever: FakeRay raises WouldHang), and a rerun stores exactly M1's rows."""
    monkeypatch.setenv(fake_ray.DIR, str(tmp_path))
    grid = spec(tiny_b0_m1, **SMALL)
    local, _, _ = local_run(monkeypatch, tmp_path, tmp_path / "local.db", grid)
    fake_ray.install(monkeypatch.setattr)
    fake = fake_ray.FakeRay(stuck=lambda job: job.checkpoint == 1, interrupt_at=2 if where == "waiting" else None)
    monkeypatch.setattr(engine_ray, "check", lambda address: fake)
    interrupts = [KeyboardInterrupt()] if where == "storing" else []

    def on_rollout(record, stored) -> None:
        if interrupts:
            raise interrupts.pop()

    with Store(tmp_path / "r.db") as store:
        with pytest.raises(KeyboardInterrupt):
            sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=2), on_rollout=on_rollout)
        assert rows(store) == {key: row for key, row in local.items() if key[0] == "B0"}
        assert sorted(fake.killed) == sorted(fake.started) and len(fake.started) == 2
        again = fake_ray.FakeRay()
        monkeypatch.setattr(engine_ray, "check", lambda address: again)
        summary = sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=2))
        assert rows(store) == local
    assert (summary.skipped, summary.ran, summary.stored) == (4, 4, 4)


def test_ray_shards_together_store_what_a_local_sweep_of_the_grid_stores(tiny_b0_m1, cluster, monkeypatch, tmp_path):
    grid = spec(tiny_b0_m1, **SMALL)
    local, local_episodes, _ = local_run(monkeypatch, cluster, tmp_path / "local.db", grid)
    clear(cluster)
    with Store(tmp_path / "r.db") as store:
        for index in (1, 2):  # shard I/2 is checkpoint I's job: 4 rollouts
            part = sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=1, shard=(index, 2)))
            assert (part.total, part.skipped, part.ran, part.stored) == (4, 0, 4, 4)
            assert {key[0] for key in rows(store)} == ({"B0"} if index == 1 else {"B0", "M1"})
        assert rows(store) == local
    assert fake_ray.episodes(cluster) == local_episodes


def test_a_fast_ray_sweep_stores_what_a_fast_local_sweep_stores(tiny_b0_m1, cluster, one_thread, monkeypatch, tmp_path):
    """The real tiny B0 and M1 under --batching fast: one forward per policy call over a horizon's trials. A
    Ray batch is one job's horizon, the trials a local sweep runs together, so each forward has the same rows
    on the same one thread (one_thread: as in an actor) and gives the same bits: rows and actions are equal."""
    grid = spec(tiny_b0_m1, batching="fast", **SMALL)
    (cluster / "tiny").touch()
    try:
        local, local_episodes, _ = local_run(monkeypatch, cluster, tmp_path / "local.db", grid)
        clear(cluster)
        with Store(tmp_path / "r.db") as store:
            sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=2))
            assert rows(store) == local
            fields = store.protocol_fields()
            assert {fields[r.protocol_id].get("batching") for r in store.records()} == {"fast"}
    finally:
        (cluster / "tiny").unlink()
    assert fake_ray.episodes(cluster) == local_episodes and sum(local_episodes.values()) == len(local) == 8
    assert {success for success, *_ in local.values()} == {True, False}


def test_a_sequential_ray_sweep_runs_the_rounds_a_local_one_runs(tiny_b0_m1, cluster, monkeypatch, tmp_path):
    grid = spec(tiny_b0_m1, sequential=Sequential(), **SMALL)
    local, local_episodes, want = local_run(monkeypatch, cluster, tmp_path / "local.db", grid)
    clear(cluster)
    with Store(tmp_path / "r.db") as store:
        got = sweep.run_sweep(store, dataclasses.replace(grid, engine="ray", workers=2))
        assert rows(store) == local
    assert got.sequential == want.sequential and got.design.rounds == want.design.rounds == SMALL["trials"]
    assert fake_ray.episodes(cluster) == local_episodes
    assert len(list(cluster.glob("*.jsonl"))) == 2  # the same two actors ran every round


@pytest.mark.parametrize("batching", ["exact", "fast"])
def test_a_ray_sweep_through_a_policy_server_actor_stores_what_a_local_sweep_stores(
    tiny_b0_m1, cluster, one_thread, monkeypatch, tmp_path, batching
):
    """--policy-server on Ray: the env actor holds no policy; the real tiny B0 and M1 run in a server actor
    (one of the cluster's 2 CPUs), which computes each row alone under exact: the same rows and actions. Under
    fast its one env actor's call is a whole batch (the driver told the server it is the one client), so the
    batch waits for no more (a minute a call else), and is the call a local sweep makes: the same rows too."""
    grid = spec(tiny_b0_m1, **SMALL, batching=batching)
    (cluster / "tiny").touch()
    try:
        local, local_episodes, _ = local_run(monkeypatch, cluster, tmp_path / "local.db", grid)
        clear(cluster)
        with Store(tmp_path / "r.db") as store:
            served = dataclasses.replace(grid, engine="ray", workers=2, policy_server=True, server_wait=60.0)
            summary = sweep.run_sweep(store, served)
            assert rows(store) == local
            batches = {r.policy_batch for r in store.records()}  # one env actor: a job's live trials per call
            assert 2.0 in batches and batches <= {1.0, 1.5, 2.0}
            assert max(r.wall_seconds for r in store.records()) < 60.0  # no call waited for the longest wait
    finally:
        (cluster / "tiny").unlink()
    assert summary.stored == 8 and fake_ray.episodes(cluster) == local_episodes
    assert len(list(cluster.glob("*.jsonl"))) == 1  # one env actor: the server holds the other CPU
    assert ray.util.list_named_actors() == []
