"""The policy server (issue 24): how it gathers requests into batches (a largest batch, a longest wait); that
under exact batching it answers every row with what the row's own policy gives, bit for bit, whoever it was
gathered with, while fast runs a checkpoint's requests as one forward; and that a rollout run through it
(run_trials on a RemotePolicy) is the rollout run on its own policy, RTC's included. The tiny B0 and M1 are
real; the simulator is faked (helpers.fake_env) except in the sweep through a server process.
"""

import dataclasses
import queue
import threading
import time

import numpy as np
import pytest
import torch
from helpers.fake_env import FakeEnv, tiny_policy_inputs

from smolmamba_cli import experts
from smolmamba_cli.evaluation import rollout, sweep
from smolmamba_cli.evaluation.policy_server import Clients, PolicyServer, RemotePolicy, Reply, Request
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.libero.suites import Task
from smolmamba_cli.results.store import Store

TASK = Task("libero_goal", 0, "open_the_drawer", "open the drawer")


@pytest.fixture(scope="module")
def loaded(tiny_b0_m1):
    """[(policy, preprocessor, postprocessor)] of the tiny B0 and M1, computing on one thread (a busy box's two
    threads contend)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield [experts.load_pretrained(path)[:3] for path in tiny_b0_m1]
    torch.set_num_threads(threads)


def chunk_request(checkpoint: int, rows: int, seed: int, noise_shape=(50, 32)) -> Request:
    noise = torch.randn(rows, *noise_shape, generator=torch.Generator().manual_seed(seed))
    return Request(checkpoint, "chunk", tiny_policy_inputs(rows, f"task {seed}", seed), noise)


def inbox(*items) -> tuple[queue.Queue, object]:
    box = queue.Queue()
    for item in items:
        box.put(item)
    return box, lambda timeout: box.get(timeout=timeout)


def test_a_batch_closes_at_its_largest_size_and_at_the_end():
    requests = [(tag, chunk_request(0, 1, tag, (2, 2))) for tag in range(5)]
    box, get = inbox(*requests)
    server = PolicyServer(None, max_rows=3, max_wait=60.0)
    assert [tag for tag, _ in server.gather(get)] == [0, 1, 2]
    box.put(None)
    assert [tag for tag, _ in server.gather(get)] == [3, 4] and server.ended  # the end closes it at once

    big = PolicyServer(None, max_rows=3, max_wait=60.0)  # a request of more rows than the largest batch goes whole
    _, get = inbox((0, chunk_request(0, 5, 0, (2, 2))), (1, chunk_request(0, 1, 1, (2, 2))))
    assert [tag for tag, _ in big.gather(get)] == [0]


def test_the_longest_wait_closes_a_batch():
    box, get = inbox((0, chunk_request(0, 1, 0, (2, 2))))
    late = threading.Timer(5.0, lambda: box.put((1, chunk_request(0, 1, 1, (2, 2)))))
    late.start()
    try:
        t0 = time.monotonic()
        assert [tag for tag, _ in PolicyServer(None, max_rows=8, max_wait=0.05).gather(get)] == [0]
        assert time.monotonic() - t0 < 4.0  # it did not wait for the late request
    finally:
        late.cancel()
    _, get = inbox(*[(tag, chunk_request(0, 1, tag, (2, 2))) for tag in range(3)])
    assert [tag for tag, _ in PolicyServer(None, max_rows=8, max_wait=0.0).gather(get)] == [0, 1, 2]  # queued: taken


def test_a_batch_with_a_request_of_every_client_waits_for_no_more():
    box, get = inbox((0, chunk_request(0, 1, 0, (2, 2))), (1, chunk_request(0, 1, 1, (2, 2))))
    late = threading.Timer(5.0, lambda: box.put((2, chunk_request(0, 1, 2, (2, 2)))))
    late.start()
    try:
        t0 = time.monotonic()
        assert [tag for tag, _ in PolicyServer(None, max_rows=8, max_wait=60.0, clients=2).gather(get)] == [0, 1]
        assert time.monotonic() - t0 < 4.0  # each client has one request in flight at most: none can come
    finally:
        late.cancel()


def test_a_batch_waits_for_no_client_that_has_left_and_for_one_that_joined():
    """Clients messages (a worker's last request asked; an actor handed a batch) change whom a batch waits for."""
    box, get = inbox((0, chunk_request(0, 1, 0, (2, 2))), (1, Clients(-1)))
    late = threading.Timer(5.0, lambda: box.put((2, chunk_request(0, 1, 2, (2, 2)))))
    late.start()
    try:
        t0 = time.monotonic()
        server = PolicyServer(None, max_rows=8, max_wait=60.0, clients=2)
        assert [tag for tag, _ in server.gather(get)] == [0] and server.clients == 1
        assert time.monotonic() - t0 < 4.0  # client 1 has left: client 0's request is the whole batch
    finally:
        late.cancel()

    joined = PolicyServer(None, max_rows=8, max_wait=60.0, clients=0)  # a Ray server before the driver's word
    _, get = inbox((None, Clients(1)), (None, Clients(1)), *[(tag, chunk_request(0, 1, tag, (2, 2))) for tag in (0, 1)])
    assert [tag for tag, _ in joined.gather(get)] == [0, 1] and joined.clients == 2


def test_exact_answers_each_request_with_its_own_policys_rows_bit_for_bit(loaded):
    policies = [ChunkPolicy(*parts, "exact") for parts in loaded]
    server = PolicyServer(lambda i: policies[i], max_rows=16, max_wait=0.0)
    requests = [chunk_request(0, 2, 1), chunk_request(1, 1, 2), chunk_request(0, 3, 3)]
    replies = server.answer(requests)
    for request, reply in zip(requests, replies):
        assert np.array_equal(reply.value, policies[request.checkpoint](request.batch, request.noise))
    assert [reply.rows for reply in replies] == [5, 1, 5]  # checkpoint 0's two requests were one call of 5 rows
    assert (server.batches, server.mean_batch) == (2, 3.0)


def test_fast_runs_a_checkpoints_requests_as_one_forward(loaded, monkeypatch):
    policy = ChunkPolicy(*loaded[1], "fast")
    forwards = []
    real = policy._forward
    monkeypatch.setattr(policy, "_forward", lambda batch, noise: forwards.append(len(noise)) or real(batch, noise))
    requests = [chunk_request(0, 2, 1), chunk_request(0, 3, 2)]
    replies = PolicyServer(lambda i: policy, max_rows=16, max_wait=0.0).answer(requests)
    assert forwards == [1, 5]  # the untimed warm-up of its first row, then one forward of all five
    for request, reply in zip(requests, replies):
        alone = ChunkPolicy(*loaded[1], "exact")(request.batch, request.noise)
        np.testing.assert_allclose(reply.value, alone, atol=1e-5)  # one forward's rows: close, not bit-equal


class Clock:
    """policy_server's time, moved on by the stand-in policies: a row of `slow` costs 1 s, of `quick` 0.01 s."""

    now = 0.0

    def perf_counter(self):
        return self.now

    monotonic = perf_counter


class Timed:
    batching = "exact"

    def __init__(self, clock, per_row):
        self.clock, self.per_row = clock, per_row

    def __call__(self, batch, noise):
        self.clock.now += self.per_row * len(noise)
        return np.zeros((len(noise), 2, 2), np.float32)


def test_a_reply_counts_its_rows_compute_not_the_other_checkpoints_and_goes_out_when_ready(monkeypatch):
    from smolmamba_cli.evaluation import policy_server

    clock = Clock()
    monkeypatch.setattr(policy_server, "time", clock)
    policies = [Timed(clock, 0.01), Timed(clock, 1.0)]
    server = PolicyServer(lambda i: policies[i], max_rows=16, max_wait=0.0)
    sent = []
    requests = [chunk_request(0, 2, 1, (2, 2)), chunk_request(1, 1, 2, (2, 2)), chunk_request(0, 3, 3, (2, 2))]
    replies = server.answer(requests, lambda i, reply: sent.append((i, clock.now)))
    assert [(i, round(at, 6)) for i, at in sent] == [(0, 0.05), (2, 0.05), (1, 1.05)]  # checkpoint 0's first
    assert [r.seconds for r in replies] == pytest.approx([0.02, 1.0, 0.03])  # its rows' share of its call
    assert [r.latency for r in replies] == pytest.approx([0.01, 1.0, 0.01])  # exact: one row's forward


def rollouts(policy, execution="sync", delay=0):
    """Trials 0..2 of TASK at N=2 on fake envs: the records and each env's actions."""
    envs = [FakeEnv(), FakeEnv(), FakeEnv()]
    records = run_trials(envs, policy, TASK, [0, 1, 2], 2, 6, model="M1", execution=execution, delay=delay)
    return records, [np.stack(env.actions) for env in envs]


# Times differ run to run; the first of the two runs warms the policy up (its cold_ms), the second finds it warm.
MEASURED = ("wall_seconds", "policy_seconds", "latency_ms_p50", "latency_ms_p90", "call_ms", "cold_ms")


@pytest.mark.parametrize("execution, delay", [("sync", 0), ("rtc", 1)])
def test_a_rollout_through_the_server_is_the_rollout_on_its_own_policy(loaded, monkeypatch, execution, delay):
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: tiny_policy_inputs(len(obs), language, 7))
    own = ChunkPolicy(*loaded[1], "exact")
    server = PolicyServer(lambda i: own, max_rows=16, max_wait=0.0)
    remote = RemotePolicy(0, own.chunk_size, own.noise_shape[1], "exact", lambda request: server.answer([request])[0])
    (want, want_actions), (got, got_actions) = rollouts(own, execution, delay), rollouts(remote, execution, delay)
    blank = dict.fromkeys(MEASURED)
    assert [dataclasses.replace(r, **blank) for r in got] == [dataclasses.replace(r, **blank) for r in want]
    assert all(np.array_equal(a, b) for a, b in zip(got_actions, want_actions))
    assert {r.policy_batch for r in got} == {3.0} and all(r.latency_ms_p50 > 0 for r in got)
    assert got[0].flops_per_call is not None  # counted by the server's policy


@pytest.mark.sim
@pytest.mark.parametrize(("batching", "wait"), [("exact", 0.0), ("fast", 0.2)])
def test_the_sweeps_server_waits_for_nothing_under_exact_and_loads_the_sweeps_checkpoints(batching, wait, monkeypatch):
    """One rule for the local server process and the Ray server actors (sweep.new_policy_server): under exact a
    batch computes its rows one by one, so waiting for more would only delay them."""
    spec = SweepSpec(
        checkpoints=["a", "b"],
        suites=["libero_object"],
        horizons=[1],
        batching=batching,
        server_batch=7,
        server_wait=0.2,
    )
    monkeypatch.setattr(sweep, "load_policy", lambda spec_, runs, index: ("loaded", spec_.batching, runs, index))
    server = sweep.new_policy_server(spec, "runs", clients=3)
    assert (server.max_rows, server.max_wait, server.clients) == (7, wait, 3)
    assert server.policy(1) == ("loaded", batching, "runs", 1)


def test_every_process_that_computes_calls_has_the_sweeps_threads_and_an_env_worker_one():
    spec = SweepSpec(checkpoints=[], suites=["libero_goal"], horizons=[1], policy_threads=3)
    before = torch.get_num_threads()
    with sweep.policy_threads(spec):
        assert torch.get_num_threads() == 3
    with sweep.policy_threads(spec, computes=False):  # a policy server's env worker only steps its envs
        assert torch.get_num_threads() == 1
    assert torch.get_num_threads() == before  # the caller's, back
    assert SweepSpec.policy_threads == 1  # one default under every engine


def test_the_layout_names_who_computes_the_calls():
    spec = SweepSpec(checkpoints=[], suites=["libero_goal"], horizons=[1])
    layouts = [
        sweep.layout(dataclasses.replace(spec, **how), in_process)
        for how, in_process in (
            ({}, True),
            ({"workers": 2}, False),
            ({"policy_server": True}, False),
            ({"engine": "ray"}, False),
            ({"engine": "ray", "policy_server": True}, False),
        )
    ]
    assert layouts == ["in-process", "workers", "policy-server", "ray", "ray+policy-server"]


COLD_S = 2.0  # far above a warm tiny call, tens of ms (a few hundred on a loaded box)


def slow_first(loaded_policy, batching="exact") -> ChunkPolicy:
    """A real tiny policy whose first call takes COLD_S more, as M1's does when it loads its fused kernel: its
    preprocessor, which every call and RTC's guided ones run first, sleeps once."""
    policy, pre, post = loaded_policy
    first = [True]

    def preprocess(batch):
        if first.pop() if first else False:
            time.sleep(COLD_S)
        return pre(batch)

    return ChunkPolicy(policy, preprocess, post, batching)


@pytest.mark.parametrize("execution, delay", [("sync", 0), ("rtc", 1)])
def test_a_policys_first_call_of_a_kind_is_warmed_up_untimed_and_recorded_apart(loaded, monkeypatch, execution, delay):
    """Cold starts are not timed: the first call's COLD_S goes to cold_ms, never into call_ms or the latency
    quantiles, and the outcome is what a warm policy gives, bit for bit."""
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: tiny_policy_inputs(len(obs), language, 7))
    policy = slow_first(loaded[1])
    (cold, cold_actions), (warm, warm_actions) = rollouts(policy, execution, delay), rollouts(policy, execution, delay)
    assert all(r.cold_ms >= 1000 * COLD_S for r in cold) and all(r.cold_ms is None for r in warm)
    assert all(len(r.call_ms) == r.policy_calls >= 3 for r in cold + warm)
    assert max(max(r.call_ms) for r in cold + warm) < 1000 * COLD_S
    assert all(r.torch_threads == 1 for r in cold + warm)  # the loaded fixture's one thread
    blank = dict.fromkeys(MEASURED)
    assert [dataclasses.replace(r, **blank) for r in cold] == [dataclasses.replace(r, **blank) for r in warm]
    assert all(np.array_equal(a, b) for a, b in zip(cold_actions, warm_actions))


def test_a_policy_server_warms_its_policy_up_and_says_so_with_its_threads(loaded):
    policy = slow_first(loaded[0])
    server = PolicyServer(lambda i: policy, max_rows=16, max_wait=0.0)
    first, second = (server.answer([chunk_request(0, 2, seed)])[0] for seed in (1, 2))
    assert first.cold >= COLD_S and first.latency < COLD_S and second.cold is None
    assert first.threads == second.threads == torch.get_num_threads()


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_sweep_through_a_policy_server_process_stores_what_an_in_process_sweep_stores(tiny_b0_m1, tmp_path):
    spec = SweepSpec(
        checkpoints=tiny_b0_m1, suites=["libero_object"], task_ids=[0], horizons=[1, 2], trials=2, max_steps=3
    )
    facts = lambda r: (r.success, r.steps, r.policy_calls, r.chunk_jump, r.obs_hash, r.flops_per_call, r.error)
    stored = []
    for name, how in (("own", {}), ("served", {"policy_server": True, "workers": 2, "server_batch": 4})):
        with Store(tmp_path / f"{name}.db") as store:
            summary = sweep.run_sweep(store, dataclasses.replace(spec, **how))
            assert summary.stored == 2 * 2 * 2
            stored.append({r.key: r for r in store.records()})
        with Store(tmp_path / f"{name}.db") as store:
            assert {run.chunk_size for run in store.runs()} == {50}  # from the checkpoints, for real-time's check
    own, served = stored
    assert {k: facts(r) for k, r in served.items()} == {k: facts(r) for k, r in own.items()}
    # The same threads whoever computes the calls, each rollout saying which layout did.
    assert {(r.engine, r.torch_threads) for r in own.values()} == {("in-process", 1)}
    assert {(r.engine, r.torch_threads) for r in served.values()} == {("policy-server", 1)}
    for records in (own, served):  # each checkpoint's first call was warmed up, apart from the timed ones
        assert {r.model for r in records.values() if r.cold_ms is not None} == {"B0", "M1"}
        assert all(len(r.call_ms) == r.policy_calls for r in records.values())
    assert all(r.chunk_jump is not None and r.error is None for r in own.values())  # the actions were compared
    assert {r.policy_batch for r in own.values()} == {2.0}  # a job's two trials, one call
    assert all(1.0 <= r.policy_batch <= 4.0 for r in served.values())


def test_a_served_rollout_records_the_servers_compute_latency_and_batch_not_its_round_trip(monkeypatch):
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: tiny_policy_inputs(len(obs), language, 7))

    def ask(request):  # a slow round trip (the batch filling), of which the server computed 0.3 s for 3 rows
        time.sleep(0.05)
        value = None if request.kind == "flops" else np.zeros((request.rows, 4, 7), np.float32)
        return Reply(value, rows=12, latency=0.02, seconds=0.3)

    records, _ = rollouts(RemotePolicy(0, 4, 7, "exact", ask))
    for r in records:
        assert r.policy_calls == 3 and r.policy_seconds == pytest.approx(0.3)  # 0.1 a call, its third of 0.3
        assert (r.latency_ms_p50, r.policy_batch, r.flops_per_call) == (20.0, 12.0, None)
        assert r.wall_seconds >= 3 * 0.05 / 3  # the round trips are its wall time
