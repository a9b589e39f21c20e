"""Alembic environment: smva always hands in an open connection (see smolmamba_cli.results.connection)."""

from alembic import context

from smolmamba_cli.results.schema import metadata

connection = context.config.attributes.get("connection")
if connection is None:
    raise RuntimeError("run migrations through `smva db upgrade` (smolmamba_cli.results.connection.upgrade)")

context.configure(
    connection=connection,
    target_metadata=metadata,
    render_as_batch=connection.dialect.name == "sqlite",  # SQLite cannot ALTER most things
)
with context.begin_transaction():
    context.run_migrations()
