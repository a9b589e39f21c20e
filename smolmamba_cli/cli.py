"""The `smva` command: registers the command functions of smolmamba_cli.commands (a thin layer over the library)."""

from __future__ import annotations

import os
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
    record,
    report,
    robot,
    suites,
    train,
)

CHATTER_LOG = "smva.log"  # under the smva cache (output.CHATTER)

app = typer.Typer(
    name="smva",
    help="Train, evaluate and analyse SmolVLA action experts with attention (B0) or Mamba-1 (M1) "
    "temporal mixers on LIBERO. Results go to one database (--db / SMVA_DB).",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command("quickstart")(quickstart.quickstart_cmd)
app.command("train")(train.train_cmd)
app.command("record")(record.record_cmd)
app.command("runs")(train.runs_cmd)
app.command("eval")(eval.eval_cmd)
app.command("sweep")(eval.sweep_cmd)
app.command("doctor")(doctor.doctor_cmd)
app.command("suites")(suites.suites_cmd)
app.command("stats")(analysis.stats_cmd)
app.command("plot")(analysis.plot_cmd)
app.command("power")(power.power_cmd)
app.command("probe", help=probe.PROBE_HELP)(probe.probe_cmd)
app.command("report")(report.report_cmd)
app.command("params")(params.params_cmd)
app.command("protocols")(protocols.protocols_cmd)

import_app = typer.Typer(help=data.IMPORT_HELP, no_args_is_help=True)
import_app.command("csv")(data.import_csv_cmd)
app.add_typer(import_app, name="import")
export_app = typer.Typer(help=data.EXPORT_HELP, no_args_is_help=True)
export_app.command("rollouts")(data.export_rollouts_cmd)
export_app.command("csv")(data.export_csv_cmd)
export_app.command("stats")(data.export_stats_cmd)
app.add_typer(export_app, name="export")
db_app = typer.Typer(help=db.DB_HELP, no_args_is_help=True)
db_app.command("upgrade")(db.upgrade_cmd)
db_app.command("current")(db.current_cmd)
app.add_typer(db_app, name="db")
robot_app = typer.Typer(help=robot.ROBOT_HELP, no_args_is_help=True)
robot_app.command("check", context_settings=robot.ROBOT_ARGS)(robot.check_cmd)
robot_app.command("import")(robot.import_cmd)
app.add_typer(robot_app, name="robot")


def main() -> None:
    """Entry point: bad input becomes one line on stderr and exit code 2; the libraries' chatter goes to
    CHATTER_LOG (SMVA_VERBOSE=1 leaves it on the terminal)."""
    from .errors import UserError

    if not os.environ.get("SMVA_VERBOSE"):
        from .fileio import cache_root
        from .output import chatter_to_log

        chatter_to_log(cache_root() / CHATTER_LOG)
    try:
        rc = app(prog_name="smva", standalone_mode=False)  # also under python -m, torchrun, accelerate
    except UserError as exc:
        common.err_console.print(f"[bold red]error:[/] {exc}", highlight=False)
        sys.exit(2)
    except KeyboardInterrupt:
        common.err_console.print("interrupted")
        sys.exit(130)
    except typer.Abort:
        sys.exit(1)
    except typer.TyperException as exc:  # typer's own copy of click's exceptions, with their exit codes
        from typer._click.exceptions import NoArgsIsHelpError, UsageError

        if isinstance(exc, UsageError) and not isinstance(exc, NoArgsIsHelpError):
            # One line, like every other bad input (click's usage and try-help lines would make three).
            where = f" (see {exc.ctx.command_path} --help)" if exc.ctx is not None else ""
            common.err_console.print(f"[bold red]error:[/] {exc.format_message().rstrip('.')}{where}", highlight=False)
        else:
            exc.show()
        sys.exit(exc.exit_code)
    sys.exit(rc if isinstance(rc, int) else 0)
