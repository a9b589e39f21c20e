"""The `smva` command: a thin layer over the library; each group lives in smolmamba_cli.commands."""

from __future__ import annotations

import sys

import typer

from .commands import (
    analysis,
    common,
    data,
    db,
    doctor,
    eval,
    params,
    power,
    probe,
    protocols,
    quickstart,
    report,
    suites,
    train,
)

app = typer.Typer(
    name="smva",
    help="Train, evaluate and analyse SmolVLA action experts with attention (B0) or Mamba-1 (M1) "
    "temporal mixers on LIBERO. Results go to one database (--db / SMVA_DB).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
for module in (quickstart, train, eval, doctor, suites, analysis, power, probe, report, params, protocols, data, db):
    module.register(app)


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2."""
    from .errors import UserError

    try:
        rc = app(standalone_mode=False)
    except UserError as exc:
        common.err_console.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(2)
    except KeyboardInterrupt:
        common.err_console.print("interrupted")
        sys.exit(130)
    except typer.Abort:
        sys.exit(1)
    except Exception as exc:  # click's usage errors carry their own exit code
        import click

        if isinstance(exc, click.ClickException):
            exc.show()
            sys.exit(exc.exit_code)
        raise
    sys.exit(rc if isinstance(rc, int) else 0)
