"""Runs (trained policies) and rollouts (one LIBERO episode each).

Revision ID: 0001
Revises:
"""

import sqlalchemy as sa
from alembic import op

revision = "0001"
down_revision = None
branch_labels = None
depends_on = None


def upgrade() -> None:
    op.create_table(
        "runs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("label", sa.String(64), nullable=False),
        sa.Column("mixer", sa.String(16)),
        sa.Column("seed", sa.Integer, nullable=False),
        sa.Column("checkpoint", sa.Text),
        sa.Column("config", sa.JSON),
        sa.Column("trainable_params", sa.BigInteger),
        sa.Column("total_params", sa.BigInteger),
        sa.Column("versions", sa.JSON),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("label", "seed", name="uq_runs_label_seed"),
    )
    op.create_table(
        "rollouts",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("run_id", sa.Integer, sa.ForeignKey("runs.id", ondelete="CASCADE"), nullable=False),
        sa.Column("suite", sa.String(32), nullable=False),
        sa.Column("task_id", sa.Integer, nullable=False),
        sa.Column("task_name", sa.Text),
        sa.Column("horizon", sa.Integer, nullable=False),
        sa.Column("trial", sa.Integer, nullable=False),
        sa.Column("init_state", sa.Integer),
        sa.Column("success", sa.Boolean, nullable=False),
        sa.Column("steps", sa.Integer),
        sa.Column("policy_calls", sa.Integer),
        sa.Column("wall_seconds", sa.Float),
        sa.Column("error", sa.Text),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.UniqueConstraint("run_id", "suite", "task_id", "horizon", "trial", name="uq_rollouts_key"),
    )


def downgrade() -> None:
    op.drop_table("rollouts")
    op.drop_table("runs")
