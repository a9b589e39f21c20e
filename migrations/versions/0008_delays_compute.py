"""Inference delay and compute per rollout (issue 21): rollouts keyed by delay and execution mode as well, with
their policy time, latency, FLOPs, chunk jump, instruction and first-observation hash; protocols gain the
engine's batching and the RTC settings.

Revision ID: 0008
Revises: 0007
"""

import sqlalchemy as sa
from alembic import op

revision = "0008"
down_revision = "0007"
branch_labels = None
depends_on = None

OLD_KEY = ("run_id", "suite", "task_id", "horizon", "trial")
NEW_KEY = ("run_id", "suite", "task_id", "horizon", "delay", "execution", "trial")
# The nullable columns measured per rollout (None: not measured, as for every rollout stored before).
MEASURED = {
    "policy_seconds": sa.Float,
    "latency_ms_p50": sa.Float,
    "latency_ms_p90": sa.Float,
    "flops_per_call": sa.BigInteger,
    "chunk_jump": sa.Float,
    "instruction": sa.Text,
    "obs_hash": lambda: sa.String(16),
}


def upgrade() -> None:
    # Rollouts stored so far ran synchronously (the robot waited for every chunk): sync, d = 0. SQLite cannot
    # change a unique key in place; batch mode rebuilds the table there and alters it on PostgreSQL.
    with op.batch_alter_table("rollouts") as batch:
        batch.add_column(sa.Column("delay", sa.Integer, nullable=False, server_default="0"))
        batch.add_column(sa.Column("execution", sa.String(8), nullable=False, server_default="sync"))
        for name, kind in MEASURED.items():
            batch.add_column(sa.Column(name, kind()))
        batch.drop_constraint("uq_rollouts_key", type_="unique")
        batch.create_unique_constraint("uq_rollouts_key", list(NEW_KEY))
    # Protocols stored so far keep batching and rtc NULL (unset) and their fingerprints (protocols.LATER_FIELDS).
    with op.batch_alter_table("protocols") as batch:
        batch.add_column(sa.Column("batching", sa.String(16)))
        batch.add_column(sa.Column("rtc", sa.JSON))


def downgrade() -> None:
    # The old key cannot hold a delay grid: refuse rather than drop the rollouts it would collide on.
    others = op.get_bind().scalar(sa.text("SELECT COUNT(*) FROM rollouts WHERE delay != 0 OR execution != 'sync'"))
    if others:
        raise RuntimeError(f"cannot downgrade below 0008: {others} rollouts are not sync at d = 0 (delete them first)")
    # Dropped in place (SQLite >= 3.35 can): rebuilding protocols would drop a table the rollouts point at.
    with op.batch_alter_table("protocols", recreate="never") as batch:
        batch.drop_column("rtc")
        batch.drop_column("batching")
    with op.batch_alter_table("rollouts") as batch:
        batch.drop_constraint("uq_rollouts_key", type_="unique")
        batch.create_unique_constraint("uq_rollouts_key", list(OLD_KEY))
        for name in reversed(MEASURED):
            batch.drop_column(name)
        batch.drop_column("execution")
        batch.drop_column("delay")
