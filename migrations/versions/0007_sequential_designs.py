"""Sequential sweeps' designs (sequential_designs): test, alpha, pair, cells, grid and the rounds run.

Revision ID: 0007
Revises: 0006
"""

import sqlalchemy as sa
from alembic import op

revision = "0007"
down_revision = "0006"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Rollouts stored so far came from fixed sweeps: no design row for them.
    op.create_table(
        "sequential_designs",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("test", sa.String(16), nullable=False),
        sa.Column("alpha", sa.Float, nullable=False),
        sa.Column("baseline", sa.String(64), nullable=False),
        sa.Column("candidate", sa.String(64), nullable=False),
        sa.Column("by_suite", sa.Boolean, nullable=False),
        sa.Column("trials", sa.Integer, nullable=False),
        sa.Column("rounds", sa.Integer, nullable=False),
        sa.Column("runs", sa.JSON, nullable=False),
        sa.Column("suites", sa.JSON, nullable=False),
        sa.Column("task_ids", sa.JSON),
        sa.Column("horizons", sa.JSON, nullable=False),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
        sa.Column("updated_at", sa.DateTime(timezone=True)),
    )


def downgrade() -> None:
    op.drop_table("sequential_designs")
