"""The Ray engine (issue 24): a sweep's jobs run on the env actors of a Ray cluster, one machine or many.

The driver (the `smva sweep` process) plans the grid as a local sweep does (evaluation.sweep), splits each
job into its horizons' batches of trials (an actor keeps its policy and its task's envs from one batch to
the next, so nothing is rebuilt for that), and hands one batch at a time to each actor. An env actor is a
CPU actor running the local workers' job function (sweep._Runner) on its own envs and policy; it hands the
batch's records back, and the driver stores each one, as a local sweep does, exactly once per key. So an
interrupted sweep (Ctrl-C in the driver) stores the batches that had ended, ends the actors still running one
and loses only those batches, and a resumed one or a shard runs as today.

A lost actor (its process or its node died, or ray.kill) loses only its batch in flight, none of whose
records were stored: the batch is handed to a new actor, at most MAX_TRIES times in all.
Ray is an optional extra (`smolmamba-cli[ray]`): without it, or without a cluster at the address given,
`check` stops the sweep before anything runs, with one line.
"""

from __future__ import annotations

import dataclasses
import socket
from collections import deque
from collections.abc import Callable, Sequence

from ..errors import UserError, param

MAX_TRIES = 3  # a batch whose actor died this often is a crash of its own, not a lost node: stop the sweep
CONNECT_SECONDS = 5.0  # an address that does not answer in this long is refused
CLOSE_SECONDS = 10.0  # closing an idle actor's envs takes well under this; a hung one is ended as it is


def check(address: str | None):
    """Ray, imported, with this process connected to the cluster at `address` (ray.init's: 'HOST:PORT',
    'auto', 'ray://HOST:PORT'; None: RAY_ADDRESS, else a new local cluster); UserError, one line, when Ray
    is not installed or nothing answers at the address. A connection made before (ray.init) is kept."""
    try:
        import ray
    except ImportError:
        raise UserError(
            f"{param('engine', 'ray')} needs Ray, an optional extra: pip install 'smolmamba-cli[ray]'"
        ) from None
    if ray.is_initialized():
        return ray
    host, port = _host_port(address)
    if host is not None:  # ray.init retries an address that does not answer for a minute or more
        try:
            socket.create_connection((host, port), timeout=CONNECT_SECONDS).close()
        except OSError as exc:
            raise UserError(f"{param('ray_address')} {address}: no Ray cluster answers there ({exc})") from None
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="warning")
    except (ConnectionError, RuntimeError, ValueError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise UserError(f"{param('ray_address')} {address}: cannot join a Ray cluster there ({first})") from None
    return ray


def _host_port(address: str | None) -> tuple[str | None, int]:
    """(host, port) of an address that names one ('HOST:PORT', 'ray://HOST:PORT'); (None, 0) otherwise."""
    if not address or address in ("auto", "local"):
        return None, 0
    rest = address.split("://", 1)[-1]
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit():
        raise UserError(f"{param('ray_address')} {address}: expected HOST:PORT, e.g. 10.0.0.1:6379")
    return host.strip("[]"), int(port)


def batches(jobs: Sequence) -> list:
    """Each job (a sweep.Job) split into one job per horizon: the unit an actor runs and hands back."""
    return [dataclasses.replace(job, trials=(pair,)) for job in jobs for pair in job.trials]


class EnvActor:
    """An env actor (a ray.remote class once Ray is imported): one CPU, its own envs and policy.

    `make_runner(spec, runs, load)` builds what runs its jobs: `collect(job)` runs one and returns its records,
    `close()` closes its envs (sweep's collecting runner, passed in: this module does not import the sweep).
    `server`: the policy server actor its policy calls go to (evaluation.server_ray); None: it loads its own."""

    def __init__(self, spec, runs, make_runner: Callable, server=None):
        import ray
        import torch

        from .server_ray import server_loader

        # The policy's threads are the sweep's under every engine (spec.policy_threads); an actor whose calls a
        # server computes only steps its envs.
        torch.set_num_threads(spec.policy_threads if server is None else 1)
        load = None if server is None else server_loader(ray, server, runs, spec.batching)
        self.runner = make_runner(spec, runs, load)

    def run(self, job) -> list:
        return self.runner.collect(job)

    def close(self) -> None:
        self.runner.close()


class RayEngine:
    """The env actors of one sweep, kept from one call of `run` to the next (a sequential sweep's rounds)."""

    def __init__(self, spec, runs, workers: int, make_runner: Callable, new_server: Callable | None = None):
        """`new_server(spec, runs, clients)`: a PolicyServer, for the policy server actors of spec.policy_server
        (evaluation.server_ray), whose env actors then hold no policy and no GPU."""
        from .server_ray import start_servers

        self.ray = check(spec.ray_address)
        options = {"num_cpus": 1}
        if spec.device.startswith("cuda") and not self.ray.cluster_resources().get("GPU", 0):
            raise UserError(f"device {spec.device}: the Ray cluster has no GPU")
        if spec.device.startswith("cuda") and not spec.policy_server:  # the actors share the GPUs (fractions allowed)
            options["num_gpus"] = min(1.0, self.ray.cluster_resources()["GPU"] / workers)
        self.servers = start_servers(self.ray, spec, runs, new_server, workers) if spec.policy_server else []
        if self.servers and self.ray.cluster_resources().get("CPU", 0) <= len(self.servers):
            self.close()
            raise UserError(
                f"the Ray cluster's {self.ray.cluster_resources().get('CPU', 0):g} CPUs leave none for an env actor "
                f"beside its {len(self.servers)} policy server(s): add CPUs, or drop {param('policy_server')}"
            )
        self._actor = self.ray.remote(**options)(EnvActor)
        self.spec, self.runs, self.workers, self.make_runner = spec, runs, workers, make_runner
        self.actors: list = []
        self.started = 0  # actors started, the lost ones' replacements included
        self.server_of: dict = {}  # id(actor) -> its policy server actor
        self.asking: set = set()  # id(actor) of the actors with a batch, counted in their server's clients

    def _new_actor(self):
        self.started += 1
        name = f"smva-env-{id(self):x}-{self.started}"  # named, so that tests can find and kill one
        server = self.servers[self.started % len(self.servers)] if self.servers else None
        actor = self._actor.options(name=name).remote(self.spec, self.runs, self.make_runner, server)
        self.server_of[id(actor)] = server
        return actor

    def _asking(self, actor, asking: bool) -> None:
        """Tell the actor's server that it starts or ends asking; waited for, so that the server hears it before
        the actor's first call and after its last."""
        if self.server_of.get(id(actor)) is not None and asking != (id(actor) in self.asking):
            (self.asking.add if asking else self.asking.discard)(id(actor))
            self.ray.get(self.server_of[id(actor)].clients.remote(1 if asking else -1))

    def run(self, jobs: Sequence, store_record: Callable) -> None:
        """Run the jobs on the actors; `store_record(job, record)` stores each record, in this process.

        Stopped (Ctrl-C, a failed job, a store error), it first stores the records of the batches that had
        ended, ends the actors still running a batch, and raises what stopped it."""
        errors = self.ray.exceptions
        todo = deque((job, 1) for job in batches(jobs))
        # An actor the cluster has no CPU for would wait, holding its batch, after the others ran out of work.
        cpus = int(self.ray.cluster_resources().get("CPU", 1)) - len(self.servers)  # a server holds one
        while len(self.actors) < min(self.workers, cpus, len(todo)):
            self.actors.append(self._new_actor())
        running: dict = {}  # result ref -> (actor, job, try)
        unstored: deque = deque()  # (job, record) of a batch handed back, not stored yet

        def hand_out(actor) -> None:
            self._asking(actor, bool(todo))
            if todo:
                job, tries = todo.popleft()
                running[actor.run.remote(job)] = (actor, job, tries)

        try:
            for actor in self.actors:
                hand_out(actor)
            while running:
                (ref,), _ = self.ray.wait(list(running), num_returns=1)
                try:
                    records = self.ray.get(ref)
                except errors.RayTaskError as exc:  # before RayActorError: a job whose server died is both
                    running.pop(ref)
                    if isinstance(exc.cause, UserError):
                        raise UserError(str(exc.cause)) from None
                    if isinstance(exc.cause, errors.RayActorError):
                        raise RuntimeError(f"a policy server actor died: {exc.cause}") from None
                    raise RuntimeError(f"env actor failed:\n{exc}") from None
                except errors.RayActorError as exc:
                    actor, job, tries = running.pop(ref)
                    if tries >= MAX_TRIES:
                        where = f"{job.task.suite} task {job.task.task_id} N={job.trials[0][0]}"
                        raise RuntimeError(f"{MAX_TRIES} env actors died running {where}: {exc}") from exc
                    self._asking(actor, False)
                    self._end(actor)  # an unavailable actor may yet be alive, holding a CPU
                    actor = self._new_actor()
                    self.actors.append(actor)
                    todo.appendleft((job, tries + 1))
                    hand_out(actor)
                    continue
                actor, job, _tries = running.pop(ref)
                unstored.extend((job, record) for record in records)
                while unstored:
                    store_record(*unstored.popleft())
                hand_out(actor)
        except BaseException:
            self._stop(running, unstored, store_record)
            raise

    def _stop(self, running: dict, unstored: deque, store_record: Callable) -> None:
        """A stopped run: store what had ended (best effort), then end the actors still running a batch (closing
        one would wait for its batch: minutes at N=1)."""
        ended, _ = self.ray.wait(list(running), num_returns=len(running), timeout=0) if running else ([], [])
        for ref in ended:
            _actor, job, _tries = running.pop(ref)
            try:
                unstored.extend((job, record) for record in self.ray.get(ref))
            except self.ray.exceptions.RayError:  # lost or failed: nothing of it to store
                pass
        try:
            while unstored:
                store_record(*unstored.popleft())
        except Exception:  # noqa: BLE001 - what stopped the run is the error to raise; a resume runs these again
            pass
        for actor, _job, _tries in running.values():
            self._end(actor)

    def _end(self, actor) -> None:
        self.ray.kill(actor)
        self.actors.remove(actor)

    def close(self) -> None:
        """Close the actors' envs, waiting at most CLOSE_SECONDS (a hung or dead actor is not waited for), and
        end them."""
        try:
            if self.actors:
                closing = [actor.close.remote() for actor in self.actors]
                self.ray.wait(closing, num_returns=len(closing), timeout=CLOSE_SECONDS)
        finally:
            for actor in self.actors + self.servers:
                self.ray.kill(actor)
            self.actors, self.servers = [], []


__all__ = ["CLOSE_SECONDS", "MAX_TRIES", "EnvActor", "RayEngine", "batches", "check"]
