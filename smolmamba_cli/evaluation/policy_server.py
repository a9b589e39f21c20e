"""The policy server (issue 24): one process per device computes the policy calls of every env worker, in batches.

An env worker's run_trials calls a RemotePolicy as it would call a ChunkPolicy of its own. The request carries
the call's policy inputs and each episode's common-random-numbers noise (evaluation.noise), so an outcome does
not depend on where it was computed. The server gathers requests into a batch until they hold `max_rows` rows
(one per episode) or `max_wait` seconds have passed since the batch's first request. It runs each checkpoint's
rows through that checkpoint's ChunkPolicy in one call, and answers each request with its own rows. Exact
batching computes each row alone, so a row is bit for bit what the worker's own policy gives. Fast runs the
gathered rows as one forward, which is what keeps a GPU busy. RTC's guided calls and FLOP counts are computed
for their request alone, as a worker's own policy computes them.

The transport is the caller's: `PolicyServer.serve` takes `get` and `put` (multiprocessing queues in the local
engine, evaluation.sweep), and a RemotePolicy takes `ask`, which sends a request and waits for its reply.
A batch that holds one request of every client is complete, so the server is told, with a Clients message in
its queue, when a client's work starts or ends: a batch never waits for a client that has nothing to ask.
"""

from __future__ import annotations

import dataclasses
import queue
import time
from collections.abc import Callable

from ..libero.env import concat_batches

KINDS = ("chunk", "rtc", "flops")  # a policy call, an RTC-guided call, a FLOP count


@dataclasses.dataclass
class Request:
    """One policy call of an env worker: its checkpoint (the sweep's index), the call's policy inputs for its
    rows and their noise, a (rows, *noise_shape) tensor; `rtc`: RTC's (left_over, delay, settings)."""

    checkpoint: int
    kind: str
    batch: dict
    noise: object
    rtc: tuple | None = None

    @property
    def rows(self) -> int:
        return len(self.noise)


@dataclasses.dataclass(frozen=True)
class Clients:
    """A message in the server's queue, in a request's place: `change` more clients (+1: one starts asking,
    -1: one has asked its last)."""

    change: int


@dataclasses.dataclass
class Reply:
    """What a request gets back: its rows' value (chunks; RTC's chunks and model-space chunks; a FLOP count),
    the rows of the batch it was computed in, one row's latency in that batch, and its rows' share of that
    batch's compute (seconds both; neither counts the wait for the batch to fill); the seconds of the untimed
    warm-up call that preceded its batch (rollout.warm_up; None: the policy was warm) and the server's torch
    threads, which run_trials records as a local policy's."""

    value: object
    rows: int
    latency: float
    seconds: float = 0.0
    cold: float | None = None
    threads: int | None = None


class PolicyServer:
    """Gathers requests into batches and answers them; `load(checkpoint)` gives a checkpoint's ChunkPolicy, loaded
    on first use and kept (a sweep has few checkpoints, and its workers move between them). `clients`: how many
    callers it serves, each with at most one request in flight, so a batch that holds one of each is complete;
    None: unknown."""

    def __init__(self, load: Callable, max_rows: int, max_wait: float, clients: int | None = None):
        self.load, self.max_rows, self.max_wait, self.clients = load, max_rows, max_wait, clients
        self.policies: dict = {}
        self.batches = self.rows = 0  # forwards run and the rows they held: their mean batch size
        self.ended = False

    def policy(self, checkpoint: int):
        if checkpoint not in self.policies:
            self.policies[checkpoint] = self.load(checkpoint)
        return self.policies[checkpoint]

    def gather(self, get: Callable) -> list:
        """The next batch of (tag, Request): its first request, waited for as long as it takes, then those that
        are queued or come within max_wait of it, until they hold max_rows rows or one request of every client.
        `get(timeout)` returns a (tag, Request), a (tag, Clients), which changes `clients`, None at the end (then
        `ended` is set and the batch so far is returned), or raises queue.Empty after `timeout` seconds (None: no
        limit)."""
        batch: list = []
        rows, deadline = 0, None
        while not batch or (rows < self.max_rows and len(batch) != self.clients):
            timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
            try:  # what is queued already is taken after the wait too
                item = get(timeout)
            except queue.Empty:
                break
            if item is None:
                self.ended = True
                break
            if isinstance(item[1], Clients):
                self.clients = None if self.clients is None else self.clients + item[1].change
                continue
            if deadline is None:
                deadline = time.monotonic() + self.max_wait
            batch.append(item)
            rows += item[1].rows
        return batch

    def answer(self, requests: list, on_reply: Callable | None = None) -> list:
        """The replies to `requests` (Request), in their order: each checkpoint's policy calls as one call.
        `on_reply(i, reply)` as each is ready, so that a request does not wait for the other checkpoints'."""
        import torch

        from .rollout import row_latency, warm_up

        replies: list = [None] * len(requests)

        def ready(i: int, reply: Reply) -> None:
            replies[i] = reply
            if on_reply is not None:
                on_reply(i, reply)

        calls: dict[int, list[int]] = {}
        for i, request in enumerate(requests):
            if request.kind not in KINDS:
                raise ValueError(f"request kind must be one of {', '.join(KINDS)}, got {request.kind!r}")
            if request.kind == "chunk":
                calls.setdefault(request.checkpoint, []).append(i)
            else:
                ready(i, self._alone(request))
        for checkpoint, members in calls.items():
            policy = self.policy(checkpoint)
            batch = concat_batches([requests[i].batch for i in members])
            noise = torch.cat([requests[i].noise for i in members])
            cold = warm_up(policy, policy, batch, noise)
            t0 = time.perf_counter()
            chunk = policy(batch, noise)
            seconds = time.perf_counter() - t0
            latency = row_latency(policy.batching, seconds, len(noise))
            self.batches += 1
            self.rows += len(noise)
            start = 0
            for i in members:
                end = start + requests[i].rows
                share = seconds * requests[i].rows / len(noise)
                ready(i, Reply(chunk[start:end], len(noise), latency, share, cold, torch.get_num_threads()))
                start = end
        return replies

    def _alone(self, request: Request) -> Reply:
        import torch

        from .rollout import flops_per_call, warm_up

        policy = self.policy(request.checkpoint)
        if request.kind == "flops":
            return Reply(flops_per_call(policy, request.batch, request.noise), request.rows, 0.0)
        from .rtc import rtc_chunks

        left_over, settings = request.rtc[0], request.rtc[1:]
        compute = lambda batch, noise, left_over: rtc_chunks(policy, batch, noise, left_over, *settings)
        cold = warm_up(policy, compute, request.batch, request.noise, left_over)
        t0 = time.perf_counter()
        chunk, raws = compute(request.batch, request.noise, left_over)
        # Its rows were computed one after another; the model-space chunks go back to a worker: on the CPU.
        seconds = time.perf_counter() - t0
        value = (chunk, [raw.cpu() for raw in raws])
        return Reply(value, request.rows, seconds / request.rows, seconds, cold, torch.get_num_threads())

    def serve(self, get: Callable, put: Callable) -> None:
        """Answer requests until `get` returns None: `put(tag, reply)` for each (tag, request) it gave."""
        while not self.ended:
            batch = self.gather(get)
            tags = [tag for tag, _request in batch]
            self.answer([request for _tag, request in batch], lambda i, reply, tags=tags: put(tags[i], reply))

    @property
    def mean_batch(self) -> float | None:
        return self.rows / self.batches if self.batches else None


class RemotePolicy:
    """A checkpoint's ChunkPolicy as an env worker sees it when a policy server computes its calls: the same
    call, `noise_shape`, `chunk_size` and `batching`. `ask(request)` sends a Request and returns its Reply.
    `served` is the last call's Reply (its batch's rows and a row's latency, which run_trials records)."""

    def __init__(self, checkpoint: int, chunk_size: int, max_action_dim: int, batching: str, ask: Callable):
        self.checkpoint, self.chunk_size, self.batching, self.ask = checkpoint, chunk_size, batching, ask
        self.noise_shape = (chunk_size, max_action_dim)
        self.served: Reply | None = None

    def _call(self, kind: str, batch: dict, noise, rtc: tuple | None = None):
        self.served = self.ask(Request(self.checkpoint, kind, batch, noise, rtc))
        return self.served.value

    def __call__(self, batch: dict, noise):
        return self._call("chunk", batch, noise)

    def guided(self, batch: dict, noise, left_over: list, delay: int, settings):
        """evaluation.rtc.rtc_chunks's chunks, computed by the server."""
        return self._call("rtc", batch, noise, (left_over, delay, settings))

    def flops(self, batch: dict, noise) -> int | None:
        """evaluation.rollout.flops_per_call's count, by the server's policy, of `batch`'s one row: copied, since
        pickle sends the whole storage of a tensor's view (every row's images)."""
        import torch

        row = {k: v.clone() if isinstance(v, torch.Tensor) else v for k, v in batch.items()}
        return self.ask(Request(self.checkpoint, "flops", row, noise.clone())).value


def remote_loader(checkpoints, batching: str, ask: Callable) -> Callable:
    """An env worker's policies under a policy server: checkpoint index -> its RemotePolicy, whose requests go
    through `ask`. `checkpoints`: the sweep's inspected experts.Checkpoint, in its order."""

    def load(index: int) -> RemotePolicy:
        ckpt = checkpoints[index]
        return RemotePolicy(index, ckpt.chunk_size, ckpt.max_action_dim, batching, ask)

    return load


__all__ = ["KINDS", "Clients", "PolicyServer", "RemotePolicy", "Reply", "Request", "remote_loader"]
