"""The pipeline's values, free of the database: a run, a protocol, a rollout, a point of a probe curve (a
LIBERO task, the key they share, is smolmamba_cli.libero.suites.Task).

results.schema holds the database rows; these are what the rest of the code passes around (the
simulator loop returns RolloutRecords, the store reads and writes them, the statistics read them).
"""

from __future__ import annotations

import dataclasses

from ..libero.suites import Task

# A rollout's key: which run (model, seed), then which trial of the run (Store.done_keys), at which
# execution horizon, inference delay and execution mode.
RUN_KEY = ("model", "seed")
TRIAL_KEY = ("suite", "task_id", "horizon", "delay", "execution", "trial")
# How a rollout executes its chunks (issue 21): sync waits for every chunk (a delay changes nothing, so sync
# runs at d = 0 only); naive swaps the late chunk in; rtc generates it with real-time chunking.
EXECUTIONS = ("sync", "naive", "rtc")
# Which processes computed a rollout's policy calls (issue 31): the sweep's own ("in-process"), spawned env
# workers each with its policy ("workers"), a policy server process between workers ("policy-server"), Ray env
# actors each with its policy ("ray") or Ray policy-server actors ("ray+policy-server"). A call's latency
# depends on it, on the torch threads and on the batch, so latencies are compared within one layout only.
LAYOUTS = ("in-process", "workers", "policy-server", "ray", "ray+policy-server")


@dataclasses.dataclass(frozen=True)
class RolloutRecord:
    """A rollout as users see it: keyed by model label and seed rather than by internal run id."""

    model: str
    seed: int
    suite: str
    task_id: int
    horizon: int
    trial: int
    success: bool
    task_name: str | None = None
    init_state: int | None = None
    steps: int | None = None
    policy_calls: int | None = None
    wall_seconds: float | None = None
    error: str | None = None
    # Since migration 0008 (issue 21); a record made before has the defaults (sync, d = 0, nothing measured).
    delay: int = 0  # control steps between a call's observation and its first executed action
    execution: str = "sync"  # EXECUTIONS
    policy_seconds: float | None = None  # the rollout's own policy time
    latency_ms_p50: float | None = None  # over its policy calls
    latency_ms_p90: float | None = None
    flops_per_call: int | None = None  # one policy call's FLOPs
    chunk_jump: float | None = None  # mean L2 jump between consecutive executed chunks; None with < 2 chunks
    instruction: str | None = None  # the language string given to the policy
    obs_hash: str | None = None  # short sha256 of the first observation after the settle steps
    # Since migration 0009 (issue 24): the mean number of rows in the policy batches the rollout's calls were
    # gathered in (a policy server's batches, else the live episodes of each call); None: not recorded.
    policy_batch: float | None = None
    # Since migration 0010 (issue 31): how its latency was measured. call_ms: each warm policy call's latency in
    # ms, in call order (a row's: its own forward under exact, the whole call under fast); cold_ms: the untimed
    # first call its policy made for this kind of input, on the rollouts of that call's batch (None on the rest);
    # torch_threads and engine (LAYOUTS): the process layout that computed the calls.
    call_ms: list | None = None
    cold_ms: float | None = None
    torch_threads: int | None = None
    engine: str | None = None
    created_at: object | None = None
    protocol_id: int | None = None  # None when storing: the unknown protocol

    @property
    def key(self) -> tuple:
        """(model, seed, suite, task_id, horizon, delay, execution, trial): unique in the database."""
        return tuple(getattr(self, f) for f in RUN_KEY + TRIAL_KEY)

    @property
    def task(self) -> Task:
        return Task(self.suite, self.task_id, self.task_name)


@dataclasses.dataclass(frozen=True)
class ProbeRecord:
    """A point of a run's chunk-error curve (see smolmamba_cli.analysis.probe), keyed by model label and seed."""

    model: str
    seed: int
    dataset: str
    split: str
    position: int
    metric: str
    value: float
    ci_low: float | None
    ci_high: float | None
    frames: int
    samples: int
    probe_seed: int | None


@dataclasses.dataclass(frozen=True)
class RunRecord:
    """A row of the runs table (results.schema.Run): a trained policy, one model label at one training seed."""

    id: int
    label: str
    mixer: str | None
    seed: int
    checkpoint: str | None
    config: dict | None
    trainable_params: int | None
    total_params: int | None
    versions: dict | None
    dataset: str | None
    dataset_revision: str | None
    steps: int | None
    precision: str | None
    param_dtypes: dict | None
    chunk_size: int | None  # actions per chunk, from its checkpoint (0010); None: not recorded
    status: str
    created_at: object
    updated_at: object | None


@dataclasses.dataclass(frozen=True)
class ProtocolRecord:
    """A row of the protocols table (results.schema.Protocol); the fields are results.protocols.PROTOCOL_FIELDS."""

    id: int
    fingerprint: str
    versions: dict | None
    max_steps: dict | None
    settle_steps: int | None
    camera_size: str | None
    policy_dtype: str | None
    precision: str | None
    device: str | None
    noise_scheme: str | None
    noise_seed: int | None
    sim_check: str | None
    batching: str | None
    rtc: dict | None
    robot: dict | None
    created_at: object


@dataclasses.dataclass(frozen=True)
class DesignRecord:
    """A row of sequential_designs (results.schema.SequentialDesign): how a sequential sweep stopped its runs'
    rollouts early (evaluation.rounds), so that a resume keeps it and the statistics know of it."""

    id: int
    test: str
    alpha: float
    baseline: str
    candidate: str
    by_suite: bool
    trials: int  # planned per task and horizon (STEP sizes its policy by them)
    rounds: int  # run so far
    runs: list  # [[label, seed], ...], sorted
    suites: list
    task_ids: list | None  # None: every task of the suites
    horizons: list
    created_at: object
    updated_at: object | None


def field_names(record_type) -> tuple[str, ...]:
    return tuple(f.name for f in dataclasses.fields(record_type))


RECORD_FIELDS = field_names(RolloutRecord)
ROLLOUT_COLUMNS = RECORD_FIELDS[2:]  # the columns that live on the rollouts table
PROBE_COLUMNS = field_names(ProbeRecord)[2:]  # those on probe_errors
