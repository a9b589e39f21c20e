"""The trials of one task at one execution horizon N, run as a batch.

All live episodes are observed together and the policy is called once per replanning step for the
whole batch (see ChunkPolicy for how it computes the rows); each episode then executes N actions of
its chunk (fewer if it ends). Under sync execution those are its first N, and every rollout has
ceil(steps / N) policy calls. Under an inference delay d (naive, rtc) call k >= 1 observes d steps before
its chunk is due and executes actions d..d+N-1 (see run_trials), so a rollout can end with a call whose
chunk never ran; all episodes of a batch share N and d, so they stay in lockstep.
Each episode's scene and sampler noise come from its own key (see evaluation.noise), so its outcome
does not depend on the rest of the batch. An exception from the simulator ends only its own rollout,
as an error result; exceptions from the policy are bugs and propagate.
"""

from __future__ import annotations

import dataclasses
import time
import weakref
from collections import Counter
from collections.abc import Callable, Sequence
from functools import partial

import numpy as np

from ..benchmarks import camera_renders, policy_inputs, view_frame
from ..libero.env import batch_row, observation_hash
from ..libero.suites import Task
from ..results.records import RolloutRecord
from .noise import chunk_noise, scene_seed
from .spec import BATCHINGS, Rtc, timing_problem

MAX_ERROR_CHARS = 500
# Which env steps render the cameras: "used", only those whose images something reads (the next policy call's
# observation, a video's frames); "all", every step, as before (the equality tests' and benchmarks' baseline).
RENDERS = ("used", "all")


class ChunkPolicy:
    """A loaded policy as a function: policy inputs for B envs and their sampler noise, a
    (B, *noise_shape) tensor -> (B, chunk_size, action_dim) env actions.

    batching "exact" (evaluation.spec.BATCHINGS) computes each episode on its own: a batched forward is
    not batch invariant (on the CPU a row's actions differ by ~1e-7 between batches of 1 and 3:
    matrix-vector vs matrix-matrix kernels), and such bits can flip an outcome, so a rollout would depend
    on who it ran with. "fast" runs the whole batch as one forward, which is what keeps a GPU busy; the
    protocol records which one ran."""

    def __init__(self, policy, preprocessor, postprocessor, batching: str = "exact"):
        if batching not in BATCHINGS:
            raise ValueError(f"batching must be one of {', '.join(BATCHINGS)}, got {batching!r}")
        self.policy, self.preprocessor, self.postprocessor = policy, preprocessor, postprocessor
        self.batching = batching
        self.chunk_size = policy.config.chunk_size
        # lerobot's flow-matching sampler draws (chunk_size, max_action_dim) noise per sample.
        self.noise_shape = (policy.config.chunk_size, policy.config.max_action_dim)

    def __call__(self, batch: dict, noise) -> np.ndarray:
        import torch

        with torch.inference_mode():
            if self.batching == "fast":
                return self._forward(batch, noise)
            rows = [self._forward(batch_row(batch, i), noise[i : i + 1]) for i in range(len(noise))]
        return np.concatenate(rows)

    def _forward(self, batch: dict, noise) -> np.ndarray:
        device = next(self.policy.parameters()).device
        chunk = self.policy.predict_action_chunk(self.preprocessor(batch), noise=noise.to(device))
        return self.postprocessor(chunk).float().cpu().numpy()


@dataclasses.dataclass(eq=False)
class _Episode:
    env: object
    trial: int
    video: object | None
    obs: dict | None = None
    obs_hash: str | None = None  # of the first observation, after the settle steps
    steps: int = 0
    calls: int = 0
    wall: float = 0.0
    policy_seconds: float = 0.0  # its share of its batched calls' time
    latencies: list[float] = dataclasses.field(default_factory=list)  # seconds, one per policy call
    batch_rows: list[int] = dataclasses.field(default_factory=list)  # rows of the batch each call was in
    cold: float | None = None  # seconds of its policy's first untimed warm-up call, if in that call's batch
    threads: int | None = None  # torch threads of the process that computed its calls
    instruction: str | None = None  # the language its policy calls were given
    chunk: np.ndarray | None = None  # env actions of the chunk now executing
    offset: int = 0  # the chunk's position executed at the first step of its block: its delay
    next: np.ndarray | None = None  # the latest call's chunk, executed from the next block on
    raw: object | None = None  # rtc: the latest call's model-space chunk (a tensor), for the next call's guidance
    observed_at: int = 0  # the step whose observation the latest call saw
    last_action: np.ndarray | None = None
    jumps: list[float] = dataclasses.field(default_factory=list)
    done: bool = False


def error_message(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0] if text else ''}".strip()[:MAX_ERROR_CHARS]


def run_trials(
    envs: Sequence,
    policy: Callable,
    task: Task,
    trials: Sequence[int],
    horizon: int,
    max_steps: int,
    *,
    noise_seed: int = 0,
    model: str = "",
    seed: int = 0,
    on_done: Callable[[RolloutRecord], None] | None = None,
    videos: dict | None = None,
    timings: Counter | None = None,
    delay: int = 0,
    execution: str = "sync",
    rtc: Rtc | None = None,
    renders: str = "used",
) -> list[RolloutRecord]:
    """Run trial k from init state k in envs[i] for each (i, k); return the records in trial order.

    `model` and `seed` name the run in the records (a sweep's checkpoint; a benchmark may leave them).
    A record's wall_seconds are its own resets and steps plus its share of the batched policy calls.

    `policy(batch, noise)` is a ChunkPolicy (or acts like one, with its `noise_shape`); `noise_seed`
    is the seed of the common random numbers.
    `execution` ("sync", "naive" or "rtc") and `delay` d set the timing (see README, "Inference delay"):
    call 0 observes at step 0 and its actions 0..N-1 run at steps 0..N-1; call k >= 1 observes at
    s_k = kN - d and its actions d..d+N-1 run at steps kN..kN+N-1. sync is d = 0; naive takes the new chunk
    as it is; rtc asks evaluation.rtc for chunks guided by the previous chunk's actions from s_k on, with
    RTC's settings `rtc` (spec.Rtc; None: its defaults).
    `on_done` gets each record as its rollout ends (to store it at once); `videos` maps a trial to a
    `VideoWriter`; `timings` accumulates seconds spent in "reset", "step", "inputs", "policy", "warm_up" and
    "flops" (the last two outside the rollouts' times: the untimed first call of each kind a policy makes,
    see warm_up, and counting one call's FLOPs, once per run_trials).
    `renders` (RENDERS): under "used" a step renders the cameras only when something reads its images: the
    step before a call's observation, and every step of a rollout with a video. At N=50 that is one step in 50,
    and the outcome is the same bit for bit (tested).
    """
    import torch

    if renders not in RENDERS:
        raise ValueError(f"renders must be one of {', '.join(RENDERS)}, got {renders!r}")
    if len(envs) < len(trials):
        raise ValueError(f"{len(trials)} trials need as many envs, got {len(envs)}")
    # The sampler draws (chunk size, action dim) noise, so the noise shape says the chunk size.
    problem = timing_problem(execution, delay, horizon, policy.noise_shape[0])
    if problem:
        raise ValueError(problem)
    if execution == "rtc":
        from .rtc import rtc_chunks  # lerobot's RTC machinery, which only RTC cells need

        rtc = rtc if rtc is not None else Rtc()
    clock = timings if timings is not None else Counter()
    results: dict[int, RolloutRecord] = {}
    flops: list[int | None] = []  # one call's FLOPs, counted on the run's first call

    def finish(ep: _Episode, success: bool, error: BaseException | None = None) -> None:
        ep.done = True
        if ep.video is not None:
            ep.video.close()
        if error is not None:
            try:  # a failed simulator is not reused: LiberoEnv rebuilds it on the next reset
                ep.env.close()
            except Exception:
                pass
        res = RolloutRecord(
            model,
            seed,
            task.suite,
            task.task_id,
            horizon,
            ep.trial,
            success,
            task_name=task.name,
            init_state=ep.trial,
            steps=ep.steps,
            policy_calls=ep.calls,
            wall_seconds=round(ep.wall, 3),
            error=None if error is None else error_message(error),
            delay=delay,
            execution=execution,
            **_call_facts(ep, flops),
        )
        results[ep.trial] = res
        if on_done is not None:
            on_done(res)

    def call(eps: list[_Episode], step: int) -> None:
        """One batched policy call for `eps`, observing at `step`: each gets its chunk in `next`."""
        t0 = time.perf_counter()
        batch = policy_inputs([ep.obs for ep in eps], task.language)
        noise = torch.stack(
            [
                chunk_noise(noise_seed, task.suite, task.task_id, ep.trial, horizon, ep.calls, policy.noise_shape)
                for ep in eps
            ]
        )
        if execution == "rtc":
            # The previous chunk's actions from this observation's step on: prev_raw[s_k - s_{k-1}:].
            left_over = [None if ep.raw is None else ep.raw[step - ep.observed_at :] for ep in eps]
            guided = getattr(policy, "guided", None)  # a policy server's (RemotePolicy) computes them itself
            compute = lambda b, n, lo: (guided or partial(rtc_chunks, policy))(b, n, lo, delay, rtc)
            args = (batch, noise, left_over)
        else:
            compute = lambda b, n: (policy(b, n), [None] * len(n))
            args = (batch, noise)
        t1 = time.perf_counter()
        cold = warm_up(policy, compute, *args)
        t2 = time.perf_counter()
        chunk, raws = compute(*args)
        t3 = time.perf_counter()
        clock["inputs"] += t1 - t0
        clock["warm_up"] += t2 - t1
        clock["policy"] += t3 - t2
        if chunk.shape[0] != len(eps) or chunk.shape[1] < delay + horizon:
            raise ValueError(f"policy returned chunk {chunk.shape} for {len(eps)} envs at N={horizon}, d={delay}")
        served = getattr(policy, "served", None)  # a policy server's reply: its batch, a row's latency and compute
        if served is not None:  # the wait for the server's batch to fill is wall time, not the policy's
            latency, rows, compute_s = served.latency, served.rows, served.seconds
            cold, threads = served.cold, served.threads
        else:
            latency = _call_latency(policy, t3 - t2, len(eps), one_by_one=execution == "rtc")
            rows, compute_s, threads = len(eps), t3 - t2, torch.get_num_threads()
        for row, ep in enumerate(eps):
            ep.calls += 1
            ep.wall += (t1 - t0 + t3 - t2) / len(eps)
            ep.policy_seconds += compute_s / len(eps)
            ep.latencies.append(latency)
            ep.batch_rows.append(rows)
            ep.cold = cold if ep.cold is None else ep.cold  # its policy's first warm-up (not RTC's later guided one)
            ep.threads = threads
            ep.instruction = task.language
            ep.next, ep.raw, ep.observed_at = chunk[row], raws[row], step
        if not flops:
            t4 = time.perf_counter()
            flops.append(flops_per_call(policy, batch, noise))
            clock["flops"] += time.perf_counter() - t4

    live: list[_Episode] = []
    for env, trial in zip(envs, trials):
        ep = _Episode(env, trial, (videos or {}).get(trial))
        t0 = time.perf_counter()
        try:
            ep.obs = env.reset_to(trial, seed=scene_seed(noise_seed, task.suite, task.task_id, trial))
        except Exception as exc:  # noqa: BLE001 - the simulator's failure becomes this rollout's error row
            ep.wall += time.perf_counter() - t0
            finish(ep, False, exc)
            continue
        ep.wall += time.perf_counter() - t0
        clock["reset"] += time.perf_counter() - t0
        ep.obs_hash = observation_hash(ep.obs)
        if ep.video is not None:
            ep.video.add(view_frame(ep.obs))
        live.append(ep)

    # Blocks of N steps in lockstep: every live episode is at the same step, so one batched call serves them.
    # Within block k (steps kN..kN+N-1), call k+1 observes at position N-d (after the block when d = 0): it reads
    # the observation of the step at position N-d-1 (at d = N, the previous block's last).
    read = (horizon - delay - 1) % horizon
    start = 0
    if live:
        call(live, 0)
    while live:
        for ep in live:
            ep.chunk, ep.offset = ep.next, start - ep.observed_at
        for j in range(horizon + 1):
            if j == horizon - delay and (callers := [ep for ep in live if not ep.done]):
                call(callers, start + j)
            if j < horizon:
                for ep in live:
                    if not ep.done:
                        render = renders == "all" or j == read or ep.video is not None
                        _step(ep, ep.chunk[ep.offset + j], j == 0, max_steps, finish, clock, render)
        live = [ep for ep in live if not ep.done]
        start += horizon
    return [results[k] for k in sorted(results)]


def _step(ep: _Episode, action: np.ndarray, first: bool, max_steps: int, finish, clock: Counter, render: bool) -> None:
    """Execute one action; `first`: the first of its chunk, so the jump from the last chunk's last counts;
    `render`: whether the cameras render (else the observation's images are blank: nothing reads them)."""
    t0 = time.perf_counter()
    try:
        with camera_renders(render):
            obs, _reward, terminated, _truncated, info = ep.env.step(action)
    except Exception as exc:  # noqa: BLE001 - see run_trials
        ep.wall += time.perf_counter() - t0
        finish(ep, False, exc)
        return
    dt = time.perf_counter() - t0
    ep.wall += dt
    clock["step"] += dt
    if first and ep.last_action is not None:
        ep.jumps.append(float(np.linalg.norm(action.astype(np.float64) - ep.last_action)))
    ep.last_action = action.astype(np.float64)
    ep.obs = obs
    ep.steps += 1
    if ep.video is not None:
        ep.video.add(view_frame(obs))
    if info["is_success"]:
        finish(ep, True)
    elif terminated or ep.steps >= max_steps:
        finish(ep, False)


def row_latency(batching: str, seconds: float, rows: int) -> float:
    """One row's latency in a call of `rows` rows that took `seconds`: exact batching computes the rows one after
    another, so a row's own forward takes seconds / rows; fast computes them in one forward, which every row
    waits for."""
    return seconds if batching == "fast" else seconds / rows


def _call_latency(policy, seconds: float, rows: int, *, one_by_one: bool = False) -> float:
    """row_latency under the policy's batching (a stand-in without one: exact). one_by_one: the call computed
    its rows one after another whatever the batching (rtc_chunks does)."""
    return row_latency("exact" if one_by_one else getattr(policy, "batching", "exact"), seconds, rows)


def call_kind(batch: dict, left_over: list | None = None) -> tuple:
    """What a call's first-use costs depend on: the shapes of its first row's tensors, and for an RTC call
    (`left_over` given) whether it is guided by a previous chunk."""
    import torch

    one = batch_row(batch, 0)
    kind = tuple((k, tuple(v.shape)) for k, v in sorted(one.items()) if isinstance(v, torch.Tensor))
    return kind if left_over is None else (*kind, ("guided", left_over[0] is not None))


def first_row(batch: dict, noise, left_over: list | None = None) -> tuple:
    """A call's arguments cut to its first row (what a warm-up computes)."""
    return (batch_row(batch, 0), noise[:1]) + (() if left_over is None else (left_over[:1],))


_WARM: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # ChunkPolicy -> the kinds of call it has made


def warm_up(policy, compute: Callable, batch: dict, noise, left_over: list | None = None) -> float | None:
    """The seconds of one untimed `compute` of the call's first row (first_row), the first time `policy` (a
    ChunkPolicy) makes a call of its kind (call_kind); None when it is warm already, and for a stand-in or a
    policy server's RemotePolicy (the server warms its own policies).

    A policy's first call loads kernels (M1's fused scan: 379 ms against 75 ms warm, 25-55 s where it must be
    compiled) and allocates its buffers; at N=50 a rollout makes about 6 calls, so a timed cold call would move
    its p90 and even its median. The warm-up's result is thrown away: calls are deterministic in their inputs
    and noise, so the timed call's outcome is unchanged."""
    if not isinstance(policy, ChunkPolicy):
        return None
    seen, kind = _WARM.setdefault(policy, set()), call_kind(batch, left_over)
    if kind in seen:
        return None
    t0 = time.perf_counter()
    compute(*first_row(batch, noise, left_over))
    seen.add(kind)
    return time.perf_counter() - t0


_FLOPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()  # ChunkPolicy -> {inputs' key: FLOPs}


def flops_per_call(policy, batch: dict, noise) -> int | None:
    """FLOPs of one policy call on the batch's first row (experts.flops), a policy server's count for its
    RemotePolicy; None for a stand-in policy.

    A call's FLOPs depend on the model and on its inputs' shapes and words, not on their values, so each
    policy counts them once per kind of input: counting runs a slow instrumented forward (several calls'
    time), which every run_trials of a sweep would otherwise repeat."""
    import torch

    if hasattr(policy, "flops"):  # a RemotePolicy: its server's policy counts them, on its row
        return policy.flops(batch_row(batch, 0), noise[:1])
    if not isinstance(policy, ChunkPolicy):
        return None
    from ..experts.flops import call_flops

    words = tuple((k, repr(v)) for k, v in sorted(batch_row(batch, 0).items()) if not isinstance(v, torch.Tensor))
    key = (call_kind(batch), words)  # the prompt's words set its token count
    counted = _FLOPS.setdefault(policy, {})
    if key not in counted:
        counted[key] = call_flops(policy, *first_row(batch, noise)).total
    return counted[key]


def _call_facts(ep: _Episode, flops: list[int | None]) -> dict:
    """A record's measurements of its policy calls and what they were given (None where it made none)."""
    lat = np.asarray(ep.latencies)
    return {
        "policy_seconds": round(ep.policy_seconds, 6) if ep.calls else None,
        "latency_ms_p50": round(1000 * float(np.percentile(lat, 50)), 3) if ep.calls else None,
        "latency_ms_p90": round(1000 * float(np.percentile(lat, 90)), 3) if ep.calls else None,
        "call_ms": [round(1000 * x, 3) for x in ep.latencies] if ep.calls else None,
        "cold_ms": None if ep.cold is None else round(1000 * ep.cold, 3),
        "torch_threads": ep.threads,
        "flops_per_call": flops[0] if flops else None,
        "chunk_jump": float(np.mean(ep.jumps)) if ep.jumps else None,
        "instruction": ep.instruction,
        "obs_hash": ep.obs_hash,
        "policy_batch": round(float(np.mean(ep.batch_rows)), 3) if ep.calls else None,
    }
