"""A protocol's robot (issue 34): rollouts imported from a real robot's lerobot-rollout dataset record the robot's
type, its control rate and how lerobot-rollout ran the policy (sync, or RTC with its settings).

Revision ID: 0011
Revises: 0010
"""

import sqlalchemy as sa
from alembic import op

revision = "0011"
down_revision = "0010"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Nullable: every protocol stored so far is a simulator's (NULL, no robot); no table rebuild needed.
    op.add_column("protocols", sa.Column("robot", sa.JSON))


def downgrade() -> None:
    with op.batch_alter_table("protocols", recreate="never") as batch:
        batch.drop_column("robot")
