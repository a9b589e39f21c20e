"""Evaluation protocols (one row per distinct protocol, referenced by every rollout); training precision on runs.

Revision ID: 0004
Revises: 0003
"""

import datetime as dt

import sqlalchemy as sa
from alembic import op

revision = "0004"
down_revision = "0003"
branch_labels = None
depends_on = None

UNKNOWN = "unknown"  # smolmamba_cli.results.protocols.UNKNOWN_FINGERPRINT, fixed here as of this revision


def upgrade() -> None:
    protocols = op.create_table(
        "protocols",
        sa.Column("id", sa.Integer, primary_key=True),
        sa.Column("fingerprint", sa.String(64), nullable=False, unique=True),
        sa.Column("versions", sa.JSON),
        sa.Column("max_steps", sa.JSON),
        sa.Column("settle_steps", sa.Integer),
        sa.Column("camera_size", sa.String(32)),
        sa.Column("policy_dtype", sa.String(32)),
        sa.Column("precision", sa.String(32)),
        sa.Column("noise_scheme", sa.String(64)),
        sa.Column("noise_seed", sa.BigInteger),
        sa.Column("sim_check", sa.Text),
        sa.Column("created_at", sa.DateTime(timezone=True), nullable=False),
    )
    # Nothing is known about how the rollouts stored so far were produced: they all get this row.
    op.bulk_insert(protocols, [{"fingerprint": UNKNOWN, "created_at": dt.datetime.now(dt.UTC)}])
    unknown_id = (
        op.get_bind().execute(sa.text("SELECT id FROM protocols WHERE fingerprint = :f"), {"f": UNKNOWN}).scalar_one()
    )
    with op.batch_alter_table("rollouts") as batch:
        batch.add_column(sa.Column("protocol_id", sa.Integer))
    op.execute(sa.text(f"UPDATE rollouts SET protocol_id = {int(unknown_id)}"))
    with op.batch_alter_table("rollouts") as batch:
        batch.alter_column("protocol_id", existing_type=sa.Integer, nullable=False)
        batch.create_foreign_key("fk_rollouts_protocol_id", "protocols", ["protocol_id"], ["id"])
        batch.create_index("ix_rollouts_protocol_id", ["protocol_id"])
    with op.batch_alter_table("runs") as batch:
        batch.add_column(sa.Column("precision", sa.String(32)))
        batch.add_column(sa.Column("param_dtypes", sa.JSON))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        batch.drop_column("param_dtypes")
        batch.drop_column("precision")
    with op.batch_alter_table("rollouts") as batch:
        batch.drop_index("ix_rollouts_protocol_id")
        batch.drop_constraint("fk_rollouts_protocol_id", type_="foreignkey")
        batch.drop_column("protocol_id")
    op.drop_table("protocols")
