"""The Ray engine's policy servers (`--engine ray --policy-server`): one actor per GPU of the cluster (one on a
cluster without GPUs), each an evaluation.policy_server.PolicyServer fed by the env actors' policy calls.

Ray runs each call of a server actor's `ask` in a thread of its own (the actor's max_concurrency, one per env
actor): the call puts its request in the server's inbox and waits for its reply, while one thread runs
PolicyServer.serve over the inbox, gathering the calls that are in flight together into batches, as the local
engine's server process gathers its queue's. Env actor i asks server i mod S.
"""

from __future__ import annotations

import queue
import threading
from collections.abc import Callable

SPARE_CALLS = 4  # threads of a server beyond one per env actor: a lost actor's ask may still be running
MAX_RESTARTS = 3  # as the env actors' MAX_TRIES
POLL_SECONDS = 1.0  # how often a waiting ask looks whether the serving thread died


class ServerActor:
    """A policy server as a Ray actor (a ray.remote class with max_concurrency MAX_CALLS once Ray is imported):
    `new_server(spec, runs, clients)` builds its PolicyServer, which loads the checkpoints on the actor's device."""

    def __init__(self, spec, runs, new_server: Callable):
        import torch

        torch.set_num_threads(spec.policy_threads)  # the sweep's under every engine (a process of its own here)
        self.inbox: queue.Queue = queue.Queue()
        self.failure: BaseException | None = None
        server = new_server(spec, runs, 0)  # the driver says when an env actor starts and ends asking (clients)
        threading.Thread(target=self._serve, args=(server,), daemon=True).start()

    def _serve(self, server) -> None:
        try:
            server.serve(lambda timeout: self.inbox.get(timeout=timeout), lambda box, reply: box.put(reply))
        except BaseException as exc:  # noqa: BLE001 - every waiting ask raises it (see ask)
            self.failure = exc

    def clients(self, change: int) -> None:
        """`change` more env actors with calls to come (the driver's: +1 when it hands an idle actor a batch, -1
        when it has none left for it), so that a batch waits for no actor that has nothing to ask."""
        from .policy_server import Clients

        self.inbox.put((None, Clients(change)))

    def ask(self, request):
        """The Reply to one Request, once the serving thread has computed it in a batch; its error if it died."""
        box: queue.Queue = queue.Queue(maxsize=1)
        self.inbox.put((box, request))
        while True:
            try:
                return box.get(timeout=POLL_SECONDS)
            except queue.Empty:
                if self.failure is not None:
                    raise self.failure from None


def start_servers(ray, spec, runs, new_server: Callable, workers: int) -> list:
    """The sweep's server actors for `workers` env actors: one per GPU of the cluster on CUDA (a fraction of one
    when the cluster has less), one CPU's on the CPU."""
    if spec.device.startswith("cuda"):
        gpus = ray.cluster_resources().get("GPU", 0)
        shares = [1.0] * int(gpus) or [gpus]
        options = [{"num_cpus": 1, "num_gpus": share} for share in shares]
    else:
        options = [{"num_cpus": 1}]
    # A lost server is restarted by Ray and its asks in flight asked again: an ask computes, it stores nothing.
    # An env actor has one ask in flight at most, and Ray starts an actor's every thread at once: size them.
    calls = -(-workers // len(options)) + SPARE_CALLS
    actor = ray.remote(max_concurrency=calls, max_restarts=MAX_RESTARTS, max_task_retries=MAX_RESTARTS)(ServerActor)
    return [actor.options(**how).remote(spec, runs, new_server) for how in options]


def server_loader(ray, server, runs, batching: str) -> Callable:
    """An env actor's `load` under the server actor `server`: its RemotePolicies, each call a Ray call of `ask`."""
    from .policy_server import remote_loader

    return remote_loader(runs.checkpoints, batching, lambda request: ray.get(server.ask.remote(request)))


__all__ = ["ServerActor", "server_loader", "start_servers"]
