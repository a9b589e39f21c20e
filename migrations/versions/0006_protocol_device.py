"""The device a protocol's policy ran on (protocols.device): CPU and GPU kernels round differently.

Revision ID: 0006
Revises: 0005
"""

import sqlalchemy as sa
from alembic import op

revision = "0006"
down_revision = "0005"
branch_labels = None
depends_on = None


def upgrade() -> None:
    # Protocols stored so far keep device NULL (not recorded) and their fingerprints: results.protocols
    # leaves an unset later field out of the fingerprint.
    with op.batch_alter_table("protocols") as batch:
        batch.add_column(sa.Column("device", sa.String(128)))


def downgrade() -> None:
    with op.batch_alter_table("protocols") as batch:
        batch.drop_column("device")
