"""What a sweep runs and how: one frozen spec, built once (by a command from its flags, or by a script) and
passed whole to run_sweep and to each worker process.

The sweep's defaults are written here only: the commands' flags take theirs from the spec. Standard library
only, so that the commands can read the defaults without importing the simulator's stack.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from ..errors import ParamError
from ..results.records import EXECUTIONS  # sync, naive, rtc: how a rollout executes its chunks (issue 21)

NOT_CHECKED = "not-checked"  # the simulator check's verdict when none ran
# How the policy batches its episodes' forwards (evaluation.rollout.ChunkPolicy): "exact", each alone, or
# "fast", one forward for the batch. Part of the protocol: it can flip an outcome's last bits.
BATCHINGS = ("exact", "fast")
# Who runs the jobs: "local", this process or its --workers processes (evaluation.sweep), or "ray", actors
# of a Ray cluster (evaluation.engine_ray).
ENGINES = ("local", "ray")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Sequential:
    """Sequential stopping (issue 22, evaluation.rounds): the grid runs in rounds, round k being trial k of
    every checkpoint, task and horizon, and after each round the cells (horizons; suites x horizons with
    by_suite) that analysis.sequential decides for baseline against candidate stop.

        baseline, candidate: model labels; None: the checkpoints' first and second label (they must have two).
        test: "paired" or "step" (analysis.sequential.TESTS).
        alpha: the family-wise error rate over the cells.
        by_suite: a cell per suite and horizon, not per horizon.
    """

    baseline: str | None = None
    candidate: str | None = None
    test: str = "paired"
    alpha: float = 0.05
    by_suite: bool = False


# RTC's prefix-attention schedules (lerobot's RTCAttentionSchedule, lower case): how the guidance's weight falls
# from the frozen prefix to the end of the overlap.
RTC_SCHEDULES = ("zeros", "ones", "linear", "exp")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Rtc:
    """The settings of lerobot's real-time chunking (evaluation.rtc) for the sweep's rtc cells; the defaults are
    lerobot 0.6.1's RTCConfig's.

        guidance: RTC's max_guidance_weight, the cap on the guidance's weight (> 0).
        schedule: RTC's prefix_attention_schedule (RTC_SCHEDULES): the weights of the previous chunk's actions,
            1 over the first d (the inference delay), then falling to 0 at the end of the overlap.
        rtc_overlap: RTC's execution_horizon, how many of the previous chunk's left-over actions the new chunk
            is blended with. Not our execution horizon N: hence the name.
    """

    guidance: float = 10.0
    schedule: str = "linear"
    rtc_overlap: int = 10

    def __post_init__(self) -> None:
        # Refused before anything runs; inside a command the message names the flag (errors.param).
        if not self.guidance > 0:
            raise ParamError("guidance", f"must be positive (RTC's max_guidance_weight), got {self.guidance}")
        if self.schedule not in RTC_SCHEDULES:
            raise ParamError("schedule", f"must be one of {', '.join(RTC_SCHEDULES)} (RTC's), got {self.schedule!r}")
        if self.rtc_overlap < 1:
            raise ParamError("rtc_overlap", f"must be at least 1 step, got {self.rtc_overlap}")


def timing_problem(execution: str, delay: int, horizon: int, chunk_size: int) -> str | None:
    """Why a cell (execution mode, delay d, horizon N) cannot run on chunks of `chunk_size`; None if it can.

    Call k >= 1 observes d steps before its chunk is due and executes its actions d..d+N-1: so d <= N (it
    observes while the previous chunk runs) and d + N <= chunk size (those actions exist)."""
    if execution not in EXECUTIONS:
        return f"execution must be one of {', '.join(EXECUTIONS)}, got {execution!r}"
    if execution == "sync" and delay:
        return f"sync execution waits for every chunk: its delay is 0, not {delay}"
    if not 0 <= delay <= horizon:
        return f"delay {delay} is outside 0..N={horizon}: a call observes while the chunk before it runs"
    if delay + horizon > chunk_size:
        return f"delay {delay} + N={horizon} exceeds the chunk size {chunk_size}: actions d..d+N-1 must exist"
    return None


@dataclasses.dataclass(frozen=True, kw_only=True)
class SweepSpec:
    """One sweep: its grid, limits and noise, what it is allowed, and where and how it runs.

    The grid, whose keys are its rollouts' (checkpoint x suite x task x horizon x delay x execution x trial):
        checkpoints: checkpoint directories, one run (label + seed) each.
        suites: suite names, groups already expanded (libero.suites.parse_suites).
        task_ids: the tasks of each suite; None: all of them.
        horizons: execution horizons N, each within 1..the checkpoints' chunk size.
        delays: inference delays d in control steps; each cell needs 0 <= d <= N and d + N <= chunk size.
        executions: execution modes (EXECUTIONS); a sync cell runs once, at d = 0, whatever the delays.
        trials: rollouts per task, horizon, delay and execution; trial k starts from init state k.
    Limits:
        max_steps: the step limit of each rollout; None: each suite's own (libero.suites.max_steps).
        sequential: run in rounds and stop the cells decided (Sequential); None: the whole grid.
    Noise:
        noise_seed: the seed of the common random numbers (evaluation.noise).
    RTC:
        rtc: lerobot's real-time chunking settings of the rtc cells (Rtc); in the protocol when one runs.
    Allowances, each recorded with the rollouts or decided against what is stored:
        allow_protocol_change: add rollouts to a run that has rollouts under another protocol.
        sim_check: the simulator check's verdict (evaluation.sim_gate) as the protocol records it: "pass ...",
            "drift allowed: ..." where --allow-sim-drift let a drifting stack run, or NOT_CHECKED.
        retry_errors: rerun the rollouts stored with a simulator error.
    Where and how it runs:
        shard: (I, N): part I of N of the grid, I counting from 1 (sweep.shard).
        workers: worker processes.
        video_dir: an MP4 per rollout goes here; None: no videos.
        device: the policies' torch device; None: CUDA when available. The protocol records it.
        engine: who runs the jobs (ENGINES): "local" processes, or "ray" actors.
        batching: how the policy batches (BATCHINGS); None: "exact" on the CPU, "fast" on CUDA. The protocol
            records it.
        ray_address: with engine "ray", the cluster to join (ray.init's address); None: RAY_ADDRESS, else a
            local cluster.
        policy_server: the env workers send their policy calls to one policy server process per device, which
            batches them (evaluation.policy_server); False: each worker loads and calls its own policies.
        server_batch: the server's largest batch, in rows (one per episode): it stops gathering requests
            when they hold this many.
        server_wait: the server's longest wait, in seconds, from a batch's first request for more.
        policy_threads: the torch threads of every process that computes policy calls, whatever the engine: a
            call's latency depends on them, so a layout change alone does not change it. Each rollout records
            them with its engine (results.records.LAYOUTS).
    Of these, only the grid's axes key a rollout; max_steps, noise, sim_check, device and
    batching are its protocol.
    """

    # The grid. Inference delays and execution modes (issue 21) are axes of it: they key rollouts.
    checkpoints: tuple[Path, ...]
    suites: tuple[str, ...]
    task_ids: tuple[int, ...] | None = None
    horizons: tuple[int, ...]
    delays: tuple[int, ...] = (0,)  # inference delays d, in control steps (sync cells run at d = 0 only)
    executions: tuple[str, ...] = ("sync",)  # EXECUTIONS
    trials: int = 10
    # Limits. Sequential stopping decides which trials run, not how one runs: not in the protocol, but recorded
    # with the runs (Store.sequential_designs).
    max_steps: int | None = None
    sequential: Sequential | None = None
    # Noise.
    noise_seed: int = 0
    # RTC's settings decide how an rtc cell's chunks are computed: in the protocol (evaluation.rtc.rtc_protocol).
    rtc: Rtc = Rtc()
    # Allowances.
    allow_protocol_change: bool = False
    sim_check: str = NOT_CHECKED
    retry_errors: bool = False
    # Where and how. The engine (issue 24) goes here; its batching, which can flip an outcome's last bits, is
    # recorded in the protocol like the device.
    shard: tuple[int, int] = (1, 1)
    workers: int = 1
    video_dir: Path | None = None
    device: str | None = None
    engine: str = "local"
    batching: str | None = None
    ray_address: str | None = None
    # The policy server (issue 24): where the forwards run, not what they compute (exact batching computes each
    # row alone whoever it is gathered with; fast's batches are in the protocol as its batching).
    policy_server: bool = False
    server_batch: int = 16  # vla-eval's figures: batches of 16, 50 ms wait
    server_wait: float = 0.05
    # One thread by default under every engine: the same latency whoever computes the call (issue 31), and on a
    # CPU box the fastest one, since the renderer's threads compete for the cores (575 ms at 2 threads in
    # process against 64 ms at 1 on Ray, B0 at N=1 on this 2-core box).
    policy_threads: int = 1

    def __post_init__(self) -> None:
        # Lists are accepted and kept as tuples: a spec is immutable, hashable, and pickled to each worker.
        for name in ("checkpoints", "suites", "task_ids", "horizons", "delays", "executions", "shard"):
            values = getattr(self, name)
            if isinstance(values, str):  # one suite name is not a sequence of one-letter suites
                raise TypeError(f"{name}: expected a sequence, got the string {values!r}")
            if values is not None:
                object.__setattr__(self, name, tuple(values))  # the dataclass way to set a frozen field
        object.__setattr__(self, "checkpoints", tuple(map(Path, self.checkpoints)))
        if self.video_dir is not None:
            object.__setattr__(self, "video_dir", Path(self.video_dir))


__all__ = [
    "BATCHINGS",
    "ENGINES",
    "EXECUTIONS",
    "NOT_CHECKED",
    "RTC_SCHEDULES",
    "Rtc",
    "Sequential",
    "SweepSpec",
    "timing_problem",
]
