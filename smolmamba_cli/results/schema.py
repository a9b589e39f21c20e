"""ORM tables of the results database at the newest Alembic revision (migrations/ builds them)."""

from __future__ import annotations

import datetime as dt

from sqlalchemy import (
    JSON,
    BigInteger,
    Boolean,
    DateTime,
    Float,
    ForeignKey,
    Integer,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship


def utcnow() -> dt.datetime:
    return dt.datetime.now(dt.UTC)


class UTCDateTime(TypeDecorator):
    """Timezone-aware UTC datetimes on every backend (SQLite hands back naive ones)."""

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value

    def process_result_value(self, value, dialect):
        if value is not None and value.tzinfo is None:
            value = value.replace(tzinfo=dt.UTC)
        return value


class Base(DeclarativeBase):
    pass


class Run(Base):
    """A trained policy: one model label (B0, M1, ...) at one training seed."""

    __tablename__ = "runs"
    __table_args__ = (UniqueConstraint("label", "seed", name="uq_runs_label_seed"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    label: Mapped[str] = mapped_column(String(64))
    mixer: Mapped[str | None] = mapped_column(String(16))
    seed: Mapped[int] = mapped_column(Integer)
    checkpoint: Mapped[str | None] = mapped_column(Text)
    config: Mapped[dict | None] = mapped_column(JSON)
    trainable_params: Mapped[int | None] = mapped_column(BigInteger)
    total_params: Mapped[int | None] = mapped_column(BigInteger)
    versions: Mapped[dict | None] = mapped_column(JSON)
    dataset: Mapped[str | None] = mapped_column(Text)
    dataset_revision: Mapped[str | None] = mapped_column(String(128))
    steps: Mapped[int | None] = mapped_column(Integer)
    precision: Mapped[str | None] = mapped_column(String(32))  # how it was trained, e.g. "lerobot", "bf16-mixed"
    param_dtypes: Mapped[dict | None] = mapped_column(JSON)  # dtype -> parameter count
    chunk_size: Mapped[int | None] = mapped_column(Integer)  # actions per chunk, from its checkpoint (0010)
    status: Mapped[str] = mapped_column(String(16), default="imported", server_default="imported")
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, onupdate=utcnow)

    rollouts: Mapped[list[Rollout]] = relationship(back_populates="run", cascade="all, delete-orphan")


class Protocol(Base):
    """One distinct evaluation protocol (see smolmamba_cli.results.protocols); rollouts point at it."""

    __tablename__ = "protocols"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    fingerprint: Mapped[str] = mapped_column(String(64), unique=True)  # sha256 of the fields, or "unknown"
    versions: Mapped[dict | None] = mapped_column(JSON)  # package -> version (mujoco, robosuite, lerobot, ...)
    max_steps: Mapped[dict | None] = mapped_column(JSON)  # suite -> step limit
    settle_steps: Mapped[int | None] = mapped_column(Integer)
    camera_size: Mapped[str | None] = mapped_column(String(32))  # "HxW"
    policy_dtype: Mapped[str | None] = mapped_column(String(32))
    precision: Mapped[str | None] = mapped_column(String(32))
    device: Mapped[str | None] = mapped_column(String(128))  # "cpu (avx2), scan cpp", "cuda (GPU model), scan triton"
    noise_scheme: Mapped[str | None] = mapped_column(String(64))
    noise_seed: Mapped[int | None] = mapped_column(BigInteger)
    sim_check: Mapped[str | None] = mapped_column(Text)  # the simulator check's verdict
    batching: Mapped[str | None] = mapped_column(String(16))  # the engine's batching ("exact", "fast")
    rtc: Mapped[dict | None] = mapped_column(JSON)  # real-time chunking's settings, when an rtc cell ran
    robot: Mapped[dict | None] = mapped_column(JSON)  # a real robot's type, fps and inference (0011); NULL: a simulator
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class Rollout(Base):
    """One LIBERO episode of a run at execution horizon N, inference delay d and execution mode."""

    __tablename__ = "rollouts"
    __table_args__ = (
        UniqueConstraint(
            "run_id", "suite", "task_id", "horizon", "delay", "execution", "trial", name="uq_rollouts_key"
        ),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    suite: Mapped[str] = mapped_column(String(64))  # LIBERO-PRO names run to 38 characters
    task_id: Mapped[int] = mapped_column(Integer)
    task_name: Mapped[str | None] = mapped_column(Text)
    horizon: Mapped[int] = mapped_column(Integer)
    delay: Mapped[int] = mapped_column(Integer, default=0, server_default="0")  # control steps
    execution: Mapped[str] = mapped_column(String(8), default="sync", server_default="sync")  # sync, naive, rtc
    trial: Mapped[int] = mapped_column(Integer)
    init_state: Mapped[int | None] = mapped_column(Integer)
    success: Mapped[bool] = mapped_column(Boolean)
    steps: Mapped[int | None] = mapped_column(Integer)
    policy_calls: Mapped[int | None] = mapped_column(Integer)
    wall_seconds: Mapped[float | None] = mapped_column(Float)
    error: Mapped[str | None] = mapped_column(Text)
    policy_seconds: Mapped[float | None] = mapped_column(Float)  # the rollout's own policy time
    latency_ms_p50: Mapped[float | None] = mapped_column(Float)  # over its policy calls
    latency_ms_p90: Mapped[float | None] = mapped_column(Float)
    flops_per_call: Mapped[int | None] = mapped_column(BigInteger)  # one policy call's (experts.flops)
    chunk_jump: Mapped[float | None] = mapped_column(Float)  # mean L2 jump between executed chunks; None: < 2
    instruction: Mapped[str | None] = mapped_column(Text)  # the language string given to the policy
    obs_hash: Mapped[str | None] = mapped_column(String(16))  # of the first observation after settling
    policy_batch: Mapped[float | None] = mapped_column(Float)  # mean rows of its calls' policy batches (0009)
    call_ms: Mapped[list | None] = mapped_column(JSON)  # each warm policy call's latency (0010)
    cold_ms: Mapped[float | None] = mapped_column(Float)  # the untimed first call of its policy, when in its batch
    torch_threads: Mapped[int | None] = mapped_column(Integer)  # of the process that computed its calls
    engine: Mapped[str | None] = mapped_column(String(24))  # the process layout (results.records.LAYOUTS)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    protocol_id: Mapped[int] = mapped_column(ForeignKey("protocols.id"), index=True)

    run: Mapped[Run] = relationship(back_populates="rollouts")


class ProbeError(Base):
    """One point of a run's chunk-error curve: a metric at one chunk position, over dataset frames."""

    __tablename__ = "probe_errors"
    __table_args__ = (UniqueConstraint("run_id", "dataset", "split", "position", "metric", name="uq_probe_errors_key"),)

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"))
    dataset: Mapped[str] = mapped_column(String(512))
    split: Mapped[str] = mapped_column(String(128))  # the episode selection, e.g. "40-49" or "last:10"
    position: Mapped[int] = mapped_column(Integer)  # 0-based index in the chunk
    metric: Mapped[str] = mapped_column(String(32))
    value: Mapped[float] = mapped_column(Float)
    ci_low: Mapped[float | None] = mapped_column(Float)
    ci_high: Mapped[float | None] = mapped_column(Float)
    frames: Mapped[int] = mapped_column(Integer)
    samples: Mapped[int] = mapped_column(Integer)
    probe_seed: Mapped[int | None] = mapped_column(Integer)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)


class SequentialDesign(Base):
    """A sequential sweep's design (evaluation.rounds): its test, alpha, pair, cells, grid and the rounds run."""

    __tablename__ = "sequential_designs"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    test: Mapped[str] = mapped_column(String(16))
    alpha: Mapped[float] = mapped_column(Float)
    baseline: Mapped[str] = mapped_column(String(64))
    candidate: Mapped[str] = mapped_column(String(64))
    by_suite: Mapped[bool] = mapped_column(Boolean)
    trials: Mapped[int] = mapped_column(Integer)
    rounds: Mapped[int] = mapped_column(Integer)
    runs: Mapped[list] = mapped_column(JSON)  # [[label, seed], ...]: runs.id would not survive an export
    suites: Mapped[list] = mapped_column(JSON)
    task_ids: Mapped[list | None] = mapped_column(JSON)
    horizons: Mapped[list] = mapped_column(JSON)
    created_at: Mapped[dt.datetime] = mapped_column(UTCDateTime, default=utcnow)
    updated_at: Mapped[dt.datetime | None] = mapped_column(UTCDateTime, onupdate=utcnow)


class Info(Base):
    """Key/value facts about the database itself, e.g. where its rows came from."""

    __tablename__ = "info"

    key: Mapped[str] = mapped_column(String(64), primary_key=True)
    value: Mapped[str] = mapped_column(Text)


metadata = Base.metadata
