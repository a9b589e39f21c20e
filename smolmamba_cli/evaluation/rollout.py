"""The trials of one task at one execution horizon N, run as a batch.

All live episodes are observed together and the policy is called once per replanning step for the
whole batch (it computes each episode on its own, see ChunkPolicy); each episode then executes the
first N actions of its chunk (fewer if it ends). So every rollout has ceil(steps / N) policy calls.
Each episode's scene and sampler noise come from its own key (see evaluation.noise), so its outcome
does not depend on the rest of the batch. An exception from the simulator ends only its own rollout,
as an error result; exceptions from the policy are bugs and propagate.
"""

from __future__ import annotations

import dataclasses
import time
from collections import Counter
from collections.abc import Callable, Sequence

import numpy as np

from ..libero.env import policy_inputs, view_frame
from ..libero.suites import Task
from ..results.records import RolloutRecord
from .noise import chunk_noise, scene_seed
from .spec import BATCHINGS

MAX_ERROR_CHARS = 500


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
            # Per-env entries (tensors, the task strings) are sliced; scalars such as next.reward are shared.
            rows = [
                self._forward(
                    {k: v[i : i + 1] if isinstance(v, torch.Tensor | list) else v for k, v in batch.items()},
                    noise[i : i + 1],
                )
                for i in range(len(noise))
            ]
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
    steps: int = 0
    calls: int = 0
    wall: float = 0.0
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
) -> list[RolloutRecord]:
    """Run trial k from init state k in envs[i] for each (i, k); return the records in trial order.

    `model` and `seed` name the run in the records (a sweep's checkpoint; a benchmark may leave them).
    A record's wall_seconds are its own resets and steps plus its share of the batched policy calls.

    `policy(batch, noise)` is a ChunkPolicy (or acts like one, with its `noise_shape`); `noise_seed`
    is the seed of the common random numbers.
    `on_done` gets each record as its rollout ends (to store it at once); `videos` maps a trial to a
    `VideoWriter`; `timings` accumulates seconds spent in "reset", "step", "inputs" and "policy".
    """
    import torch

    if len(envs) < len(trials):
        raise ValueError(f"{len(trials)} trials need as many envs, got {len(envs)}")
    clock = timings if timings is not None else Counter()
    results: dict[int, RolloutRecord] = {}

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
        )
        results[ep.trial] = res
        if on_done is not None:
            on_done(res)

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
        if ep.video is not None:
            ep.video.add(view_frame(ep.obs))
        live.append(ep)

    while live:
        t0 = time.perf_counter()
        batch = policy_inputs([ep.obs for ep in live], task.language)
        noise = torch.stack(
            [
                chunk_noise(noise_seed, task.suite, task.task_id, ep.trial, horizon, ep.calls, policy.noise_shape)
                for ep in live
            ]
        )
        t1 = time.perf_counter()
        chunk = policy(batch, noise)
        t2 = time.perf_counter()
        clock["inputs"] += t1 - t0
        clock["policy"] += t2 - t1
        if chunk.shape[0] != len(live) or chunk.shape[1] < horizon:
            raise ValueError(f"policy returned chunk {chunk.shape} for {len(live)} envs at N={horizon}")
        for ep in live:
            ep.calls += 1
            ep.wall += (t2 - t0) / len(live)
        for j in range(horizon):
            for row, ep in enumerate(live):
                if not ep.done:
                    _step(ep, chunk[row, j], max_steps, finish, clock)
        live = [ep for ep in live if not ep.done]
    return [results[k] for k in sorted(results)]


def _step(ep: _Episode, action: np.ndarray, max_steps: int, finish, clock: Counter) -> None:
    t0 = time.perf_counter()
    try:
        obs, _reward, terminated, _truncated, info = ep.env.step(action)
    except Exception as exc:  # noqa: BLE001 - see run_trials
        ep.wall += time.perf_counter() - t0
        finish(ep, False, exc)
        return
    dt = time.perf_counter() - t0
    ep.wall += dt
    clock["step"] += dt
    ep.obs = obs
    ep.steps += 1
    if ep.video is not None:
        ep.video.add(view_frame(obs))
    if info["is_success"]:
        finish(ep, True)
    elif terminated or ep.steps >= max_steps:
        finish(ep, False)
