"""Wider rollouts.suite: LIBERO-PRO suite names run to 38 characters (libero_object_not_matched_two_episodes).

Revision ID: 0005
Revises: 0004
"""

import sqlalchemy as sa
from alembic import op

revision = "0005"
down_revision = "0004"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # SQLite ignores VARCHAR lengths but PostgreSQL refuses longer values; batch mode covers both.
    with op.batch_alter_table("rollouts") as batch:
        batch.alter_column("suite", type_=sa.String(64), existing_type=sa.String(32), existing_nullable=False)


def downgrade() -> None:
    with op.batch_alter_table("rollouts") as batch:
        batch.alter_column("suite", type_=sa.String(32), existing_type=sa.String(64), existing_nullable=False)
