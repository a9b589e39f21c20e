"""The one thing pyproject.toml cannot say: the top-level migrations/ ships inside the package.

`[tool.setuptools.packages.find]` finds only folders under smolmamba_cli/, and it cannot be combined
with a list of extra packages; so the packages are found here and the Alembic scripts mapped in as
smolmamba_cli.migrations (smolmamba_cli.results.connection finds them there, or in a checkout's migrations/).
"""

from setuptools import find_namespace_packages, setup

setup(
    # Namespace discovery: data folders such as experts/presets/ are packages too, so their files ship.
    packages=[
        *find_namespace_packages(include=["smolmamba_cli*"], exclude=["*__pycache__"]),
        "smolmamba_cli.migrations",
        "smolmamba_cli.migrations.versions",
    ],
    package_dir={"smolmamba_cli.migrations": "migrations"},
)
