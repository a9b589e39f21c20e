"""Offline chunk-error probe: per-position action error of a run's predicted chunks on dataset frames.

Revision ID: 0003
Revises: 0002
"""

import sqlalchemy as sa
from alembic import op

revision = "0003"
down_revision = "0002"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # One row per (run, dataset, split, chunk position, metric): a long table, so that a new metric
    # needs no migration.
    op.create_table(
        "probe_errors",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("dataset", sa.String(512), nullable=False),
        sa.Column("split", sa.String(128), nullable=False),
        sa.Column("position", sa.Integer, nullable=False),
        sa.Column("metric", sa.String(32), nullable=False),
        sa.Column("value", sa.Float, nullable=False),
        sa.Column("ci_low", sa.Float),
        sa.Column("ci_high", sa.Float),
        sa.Column("frames", sa.Integer, nullable=False),
        sa.Column("samples", sa.Integer, nullable=False),
        sa.Column("probe_seed", sa.Integer),  # of the frame choice, the noise and the bootstrap
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("run_id", "dataset", "split", "position", "metric", name="uq_probe_errors_key"),
    )


def downgrade() -> None:
    op.drop_table("probe_errors")
