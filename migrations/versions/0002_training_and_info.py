"""Training bookkeeping on runs, and a key/value table for database provenance.

Revision ID: 0002
Revises: 0001
"""

import sqlalchemy as sa
from alembic import op

revision = "0002"
down_revision = "0001"
branch_labels = None
depends_on = None


def upgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("dataset", sa.Text))
        batch.add_column(sa.Column("dataset_revision", sa.String(128)))
        batch.add_column(sa.Column("steps", sa.Integer))
        # Runs stored before this revision were imported results, not trainings we watched.
        batch.add_column(sa.Column("status", sa.String(16), nullable=False, server_default="imported"))
        batch.add_column(sa.Column("updated_at", sa.DateTime(timezone=True)))
    op.create_table(
        "info",
        sa.Column("key", sa.String(64), primary_key=True),
        sa.Column("value", sa.Text, nullable=False),
    )


def downgrade() -> None:
    op.drop_table("info")
    with op.batch_alter_table("runs") as batch:
        for name in ("updated_at", "status", "steps", "dataset_revision", "dataset"):
            batch.drop_column(name)
