"""Latency that says how it was measured (issue 31): each rollout's warm call latencies, its cold first call,
the torch threads and engine that computed its calls; each run's chunk size, read from its checkpoint.

Revision ID: 0010
Revises: 0009
"""

import sqlalchemy as sa
from alembic import op

revision = "0010"
down_revision = "0009"
branch_labels = None
depends_on = None

# Nullable: rows stored so far did not measure them (NULL, not measured). Adding nullable columns needs no
# table rebuild on SQLite or PostgreSQL.
ROLLOUT_COLUMNS = {
    "call_ms": sa.JSON,
    "cold_ms": sa.Float,
    "torch_threads": sa.Integer,
    "engine": lambda: sa.String(24),
}


def upgrade() -> None:
    for name, kind in ROLLOUT_COLUMNS.items():
        op.add_column("rollouts", sa.Column(name, kind()))
    op.add_column("runs", sa.Column("chunk_size", sa.Integer))


def downgrade() -> None:
    # Dropped in place (SQLite >= 3.35 can), as 0009 does: no rebuild of a table others point at.
    with op.batch_alter_table("runs", recreate="never") as batch:
        batch.drop_column("chunk_size")
    with op.batch_alter_table("rollouts", recreate="never") as batch:
        for name in reversed(ROLLOUT_COLUMNS):
            batch.drop_column(name)
