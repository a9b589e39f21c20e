"""Alembic scripts of the results database; shipped in the wheel as smolmamba_cli.migrations."""
