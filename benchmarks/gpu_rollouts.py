"""Rollout cost at the paper's size: rollouts an hour, the share spent in the policy, and the GPU's busy fraction.

    python benchmarks/gpu_rollouts.py [--suite libero_object] [--task 0] [--trials 10] [--max-steps M] [--json F]
    python benchmarks/gpu_rollouts.py --tiny     # CPU smoke check: tiny experts, 2 trials, 4 steps

Both experts (B0 attention, M1 Mamba) are built with random weights on the SmolVLM2-500M
architecture ("paper-arch" preset, offline), one task's trials run as one batch at N=1 and N=50
(one batched policy call per replanning step), on the same environments, under each --batching
(exact: each row's forward alone; fast: one batched forward), with rollouts an hour. Random policies never
succeed, so every rollout runs to the step limit (the suite's by default): the worst case.

With --server-workers K (> 0), each (N, batching) runs once more as the policy server runs it
(evaluation.policy_server): the trials split over K env worker processes, whose RemotePolicy asks go to a
PolicyServer in this process, which batches them as the local engine's does (--server-batch rows, one request
of each worker, and under fast --server-wait-ms).

The GPU's busy fraction: NVML's utilization (the share of each sample period in which a kernel ran; the whole
card's, so other processes on it count), sampled in a thread during each configuration's rollouts, when torch
can read it (pynvml, from nvidia-ml-py); else the share of the wall time spent inside the policy calls, each of
which ends synchronized (the chunk is copied to the CPU); on the CPU "n/a (CPU)". Each row says which.
It needs the project installed (make setup) and the LIBERO assets: run it on a GPU box set up for the project.
"""

import argparse
import json
import math
import multiprocessing as mp
import pickle
import queue
import threading
import time
import traceback
from collections import Counter
from collections.abc import Callable

import torch

from smolmamba_cli import experts
from smolmamba_cli.evaluation.policy_server import PolicyServer, RemotePolicy
from smolmamba_cli.evaluation.rollout import ChunkPolicy, run_trials
from smolmamba_cli.evaluation.spec import SweepSpec
from smolmamba_cli.libero.env import EnvPool, policy_inputs, suite_tasks
from smolmamba_cli.libero.suites import max_steps as suite_max_steps

CAMERA = (256, 256)
NVML, SYNCED, NO_GPU = "nvml", "policy calls, synchronized", "n/a (CPU)"


def build(mixer: str, preset: str, device: str) -> ChunkPolicy:
    config = experts.make_config(mixer, preset=preset, device=device)
    stats = {
        "observation.state": {"mean": torch.zeros(8), "std": torch.ones(8)},
        "action": {"mean": torch.zeros(7), "std": torch.full((7,), 0.3)},
    }
    pre, post = experts.make_processors(config, stats)
    return ChunkPolicy(experts.make_policy(config, device).eval(), pre, post)


# ------------------------------------------------------------------------------ the GPU's busy fraction


def nvml_reader(device: str) -> Callable[[], float] | None:
    """The card's utilization as a fraction, read through NVML; None where it cannot be read (the CPU, or no
    pynvml: torch.cuda.utilization imports it)."""
    if device != "cuda":
        return None
    read = lambda: torch.cuda.utilization() / 100
    try:
        read()
    except Exception:  # noqa: BLE001 - no pynvml, or a driver that does not answer: the synchronized share
        return None
    return read


class Sampler:
    """Reads `read()` every `period` seconds in a thread while in its `with` block; `mean` of what it read."""

    def __init__(self, read: Callable[[], float], period: float = 0.1):
        self.read, self.period = read, period
        self.samples: list[float] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(self.period):
            self.samples.append(self.read())

    def __enter__(self) -> "Sampler":
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()

    @property
    def mean(self) -> float | None:
        return sum(self.samples) / len(self.samples) if self.samples else None


class Busy:
    """One configuration's busy fraction, from NVML when `read` is given, else from the policy calls' seconds."""

    def __init__(self, device: str, read: Callable[[], float] | None):
        self.source = NO_GPU if device != "cuda" else NVML if read is not None else SYNCED
        self.sampler = Sampler(read) if self.source == NVML else None

    def __enter__(self) -> "Busy":
        if self.sampler is not None:
            self.sampler.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self.sampler is not None:
            self.sampler.__exit__(*exc)

    def fraction(self, policy_seconds: float, wall: float) -> float | None:
        if self.source == NVML:
            return self.sampler.mean
        return policy_seconds / wall if self.source == SYNCED else None


def busy_text(row: dict) -> str:
    if row["gpu_busy"] is None:
        return "GPU busy n/a (CPU)" if row["gpu_busy_source"] == NO_GPU else "GPU busy: no sample"
    return f"GPU busy {100 * row['gpu_busy']:.0f}% ({row['gpu_busy_source']})"


# ------------------------------------------------------------------------------ the policy server's rows


class TimedServer(PolicyServer):
    """A PolicyServer that adds up the seconds of its batches' policy calls (each ends on the CPU: synchronized)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seconds = 0.0

    def answer(self, requests: list, on_reply: Callable | None = None) -> list:
        t0 = time.perf_counter()
        try:
            return super().answer(requests, on_reply)
        finally:
            self.seconds += time.perf_counter() - t0


def env_worker(index: int, suite: str, task_id: int, trials: list, job_q, request_q, reply_q, result_q) -> None:
    """One env worker process: builds its envs once, then runs each job's rollouts with a RemotePolicy whose
    asks go to the server; puts ("ready"|"done"|"failed", index, payload) on result_q."""
    try:
        torch.set_num_threads(1)  # the policy's work is the server's
        task = suite_tasks(suite, [task_id])[0]
        pool = EnvPool()
        envs = pool.get(task, CAMERA, len(trials))
        for env, k in zip(envs, trials):
            env.reset_to(k)
        result_q.put(("ready", index, None))

        def ask(request):  # pickled by their sender, as the local engine's (evaluation.sweep._remote_loader)
            request_q.put(pickle.dumps((index, request)))
            return pickle.loads(reply_q.get())

        for horizon, batching, max_steps, noise_shape in iter(job_q.get, None):
            remote = RemotePolicy(0, noise_shape[0], noise_shape[1], batching, ask)
            clock = Counter()
            results = run_trials(envs, remote, task, trials, horizon, max_steps, timings=clock)
            result_q.put(("done", index, (results, clock)))
        pool.close()
    except Exception:  # noqa: BLE001 - handed to the parent, which stops with it
        result_q.put(("failed", index, traceback.format_exc()))


class EnvWorkers:
    """K env worker processes over the trials (trial k to worker k mod K) and the queues to them."""

    def __init__(self, task, trials: list, workers: int):
        ctx = mp.get_context("spawn")  # a fresh interpreter each: no inherited EGL contexts or torch threads
        self.request_q, self.result_q = ctx.Queue(), ctx.Queue()
        self.reply_qs = [ctx.Queue() for _ in range(workers)]
        self.job_qs = [ctx.Queue() for _ in range(workers)]
        self.groups = [trials[i::workers] for i in range(workers)]
        self.procs = [
            ctx.Process(target=env_worker, args=(i, task.suite, task.task_id, group, *self.queues(i)), daemon=True)
            for i, group in enumerate(self.groups)
        ]
        for proc in self.procs:
            proc.start()
        self.collect("ready")

    def queues(self, i: int) -> tuple:
        return self.job_qs[i], self.request_q, self.reply_qs[i], self.result_q

    def collect(self, kind: str) -> list:
        """Each worker's payload of its next `kind` message; raises when one fails or dies."""
        payloads: list = [None] * len(self.procs)
        left = len(self.procs)
        while left:
            try:
                got, index, payload = self.result_q.get(timeout=2.0)
            except queue.Empty:
                dead = [proc.exitcode for proc in self.procs if proc.exitcode is not None]
                if dead:
                    raise RuntimeError(f"an env worker stopped (exit codes {dead})") from None
                continue
            if got != kind:
                raise RuntimeError(f"env worker {index} failed:\n{payload}")
            payloads[index], left = payload, left - 1
        return payloads

    def run(self, server: PolicyServer, job: tuple) -> list:
        """The job's (results, clock) of each worker, its policy calls served by `server` in this thread: the
        thread the one-batch rows call the policy in (on a loaded CPU, torch in another thread runs several times
        faster than in the main one, which would credit the server with torch's threading)."""
        outcome: dict = {}

        def wait() -> None:
            try:
                outcome["done"] = self.collect("done")
            except Exception as exc:  # noqa: BLE001 - raised in this thread, once the server has stopped
                outcome["error"] = exc
            finally:
                self.request_q.put(None)  # the server ends once the workers have

        thread = threading.Thread(target=wait, daemon=True)
        thread.start()
        for job_q in self.job_qs:
            job_q.put(job)

        def get(timeout):
            item = self.request_q.get(timeout=timeout)
            return None if item is None else pickle.loads(item)

        server.serve(get, lambda i, reply: self.reply_qs[i].put(pickle.dumps(reply)))
        thread.join()
        if "error" in outcome:
            raise outcome["error"]
        return outcome["done"]

    def close(self) -> None:
        for job_q in self.job_qs:
            job_q.put(None)
        for proc in self.procs:
            proc.join(timeout=30)
            if proc.is_alive():
                proc.terminate()


# ------------------------------------------------------------------------------ one configuration


def measured(model: str, horizon: int, batching: str, engine: str, trials: int, device: str) -> dict:
    return {
        "model": model,
        "horizon": horizon,
        "batching": batching,
        "engine": engine,
        "trials": trials,
        "device": device,
    }


def figures(
    row: dict,
    results: list,
    wall: float,
    policy_seconds: float,
    calls: int,
    steps_clock: float,
    busy: Busy,
    mean_batch: float | None,
) -> dict:
    """The row's figures; `wall` leaves out the one FLOP count of the run (an instrumented forward, not a
    rollout's cost)."""
    steps = sum(r.steps for r in results)
    busy_fraction = busy.fraction(policy_seconds, wall)
    return row | {
        "steps": steps,
        "wall_s": round(wall, 2),
        "s_per_rollout": round(wall / len(results), 2),
        "rollouts_per_hour": round(3600 * len(results) / wall),
        "policy_share": round(policy_seconds / wall, 3),
        "gpu_busy": None if busy_fraction is None else round(busy_fraction, 3),
        "gpu_busy_source": busy.source,
        "batched_calls": calls,
        "ms_per_batched_call": round(1000 * policy_seconds / max(1, calls), 1),
        "mean_batch_rows": None if mean_batch is None else round(mean_batch, 2),
        "ms_per_env_step": round(1000 * steps_clock / max(1, steps), 1),
        "errors": sum(r.error is not None for r in results),
    }


def one_batch(policy, envs, task, trials, horizon, max_steps, device, read, row) -> tuple[dict, Counter]:
    clock = Counter()
    with Busy(device, read) as busy:
        t0 = time.perf_counter()
        results = run_trials(envs, policy, task, trials, horizon, max_steps, timings=clock)
        wall = time.perf_counter() - t0 - clock["flops"]
    assert all(r.policy_calls == math.ceil(r.steps / horizon) for r in results)
    calls = max(r.policy_calls for r in results)
    batches = [r.policy_batch for r in results if r.policy_batch is not None]
    mean = sum(batches) / len(batches) if batches else None
    return figures(row, results, wall, clock["policy"], calls, clock["step"], busy, mean), clock


def served(policy, workers: EnvWorkers, args, horizon, max_steps, device, read, row) -> dict:
    # As the local engine's server: a batch is complete with one request of each worker, and under exact it
    # waits for nothing (a batch computes its rows one by one there, no faster together).
    wait = 0.0 if policy.batching == "exact" else args.server_wait_ms / 1000
    server = TimedServer(lambda _checkpoint: policy, args.server_batch, wait, clients=len(workers.procs))
    with Busy(device, read) as busy:
        t0 = time.perf_counter()
        done = workers.run(server, (horizon, policy.batching, max_steps, policy.noise_shape))
        # The workers' one FLOP count each ran at the same time; the longest is the one the wall time waited for.
        wall = time.perf_counter() - t0 - max(clock["flops"] for _results, clock in done)
    results = [r for results, _clock in done for r in results]
    assert all(r.policy_calls == math.ceil(r.steps / horizon) for r in results)
    steps_clock = sum(clock["step"] for _results, clock in done) / len(done)  # the workers step side by side
    return figures(row, results, wall, server.seconds, server.batches, steps_clock, busy, server.mean_batch)


def print_row(row: dict, clock: Counter | None = None) -> None:
    reset = f", reset {clock['reset'] / row['trials']:.1f} s/rollout" if clock is not None else ""
    batch = "" if row["mean_batch_rows"] is None else f", {row['mean_batch_rows']:.1f} rows a batch"
    print(
        f"  N={row['horizon']:>2} {row['batching']:<5} {row['engine']}: {row['s_per_rollout']:.2f} s per rollout "
        f"({row['rollouts_per_hour']} an hour), policy {100 * row['policy_share']:.0f}% "
        f"({row['batched_calls']} batched calls of {row['ms_per_batched_call']:.0f} ms{batch}), {busy_text(row)}, "
        f"env step {row['ms_per_env_step']:.0f} ms{reset}"
    )


def machine(device: str) -> dict:
    cpu = f"cpu ({torch.backends.cpu.get_cpu_capability()})"
    return {
        "device": torch.cuda.get_device_name() if device == "cuda" else cpu,
        "torch": torch.__version__,
        "cuda": torch.version.cuda,
        "torch_threads": torch.get_num_threads(),
    }


def parse(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tiny", action="store_true", help="tiny experts on the CPU, 2 trials, 4 steps")
    ap.add_argument("--suite", default="libero_object")
    ap.add_argument("--task", type=int, default=0)
    ap.add_argument("--trials", type=int)
    ap.add_argument("--max-steps", type=int)
    ap.add_argument("--horizons", default="1,50")
    ap.add_argument("--batching", default="exact,fast", help="ChunkPolicy batchings, comma-separated")
    ap.add_argument("--server-workers", type=int, help="env worker processes of the policy server's rows; 0: none")
    ap.add_argument("--server-batch", type=int, default=SweepSpec.server_batch, help="the server's largest batch")
    ap.add_argument("--server-wait-ms", type=float, default=1000 * SweepSpec.server_wait)
    ap.add_argument("--json", "--out", dest="json", help="also write the machine and the rows as JSON here")
    args = ap.parse_args(argv)
    args.trials = args.trials or (2 if args.tiny else 10)
    args.server_workers = args.server_workers if args.server_workers is not None else (2 if args.tiny else 5)
    if not 0 <= args.server_workers <= args.trials:
        ap.error(f"--server-workers must be 0..{args.trials} (the trials), got {args.server_workers}")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse(argv)
    preset, device = ("tiny", "cpu") if args.tiny else ("paper-arch", "cuda" if torch.cuda.is_available() else "cpu")
    trials = list(range(args.trials))
    max_steps = args.max_steps or (4 if args.tiny else suite_max_steps(args.suite))
    horizons = [int(h) for h in args.horizons.split(",")]
    task = suite_tasks(args.suite, [args.task])[0]
    host, read = machine(device), nvml_reader(device)
    print(
        f"{task.suite} task {task.task_id}: {len(trials)} trials, {max_steps} steps max, preset {preset}, "
        f"device {host['device']}, torch {host['torch']}, CUDA {host['cuda']}, torch threads {host['torch_threads']}, "
        f"GPU busy from {Busy(device, read).source}"
    )

    pool = EnvPool()
    t0 = time.perf_counter()
    envs = pool.get(task, CAMERA, len(trials))
    first = [env.reset_to(k) for env, k in zip(envs, trials)]
    print(f"env build + first reset: {(time.perf_counter() - t0) / len(trials):.1f} s per env")
    workers = EnvWorkers(task, trials, args.server_workers) if args.server_workers else None
    server_engine = f"server ({args.server_workers} env workers)"
    rows = []
    try:
        for mixer in ("attention", "mamba"):
            t0 = time.perf_counter()
            policy = build(mixer, preset, device)
            model = experts.label_of(mixer)
            # Warm-up: CUDA context, kernels, allocator.
            policy(policy_inputs(first, task.language), torch.zeros(len(first), *policy.noise_shape))
            print(f"\n{model}: built in {time.perf_counter() - t0:.1f} s")
            for horizon, batching in [(h, b) for h in horizons for b in args.batching.split(",")]:
                policy.batching = batching
                row = measured(model, horizon, batching, "one batch", len(trials), host["device"])
                row, clock = one_batch(policy, envs, task, trials, horizon, max_steps, device, read, row)
                rows.append(row)
                print_row(row, clock)
                if workers is not None:
                    row = measured(model, horizon, batching, server_engine, len(trials), host["device"])
                    rows.append(served(policy, workers, args, horizon, max_steps, device, read, row))
                    print_row(rows[-1])
            del policy
            if device == "cuda":
                torch.cuda.empty_cache()
    finally:
        if workers is not None:
            workers.close()
        pool.close()
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": host, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
