"""Policy-server batch size per rollout (issue 24): the mean number of rows in the policy batches its calls
were gathered in.

Revision ID: 0009
Revises: 0008
"""

import sqlalchemy as sa
from alembic import op

revision = "0009"
down_revision = "0008"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Nullable: rollouts stored so far did not record their batches (NULL, not measured). Adding a nullable
    # column needs no table rebuild on SQLite or PostgreSQL.
    op.add_column("rollouts", sa.Column("policy_batch", sa.Float))


def downgrade() -> None:
    # Dropped in place (SQLite >= 3.35 can), as 0008 drops protocols' columns: no rebuild of rollouts.
    with op.batch_alter_table("rollouts", recreate="never") as batch:
        batch.drop_column("policy_batch")
