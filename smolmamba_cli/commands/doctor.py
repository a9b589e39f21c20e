"""`smva doctor`: check this machine's simulator stack before a sweep."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from ..errors import UserError
from ..specs import csv_list
from .common import JsonOption, console, err_console, flag_errors


@flag_errors()
def doctor_cmd(
    quick: Annotated[
        bool,
        typer.Option(
            "--quick",
            help="Settle only the scenes that moved under newer "
            "MuJoCo releases (libero_spatial 5 and libero_10 0, init state 0; "
            "about 1 min on 2 cores) instead of all 40 tasks x init states 0-9 "
            "(about 20 min on 2 cores).",
        ),
    ] = False,
    tol_mm: Annotated[
        float | None,
        typer.Option("--tol-mm", min=0.0, help="Largest position difference from the reference, in mm (default 2)."),
    ] = None,
    tol_deg: Annotated[
        float | None,
        typer.Option(
            "--tol-deg", min=0.0, help="Largest orientation difference from the reference, in degrees (default 2)."
        ),
    ] = None,
    reference: Annotated[
        Path | None,
        typer.Option(
            "--reference",
            help="Pose table to compare with "
            "(default: the one shipped with smva; make one with "
            "scripts/make_reference_poses.py).",
        ),
    ] = None,
    checks: Annotated[
        str | None,
        typer.Option(
            "--checks",
            help="Run only these checks, comma-separated: versions, rendering, orientation, physics (default: all; "
            "Meta-World: versions, rendering, experts).",
        ),
    ] = None,
    benchmark: Annotated[
        str,
        typer.Option(
            "--benchmark",
            help="libero, or metaworld: its pins, rendering, and each task's scripted expert succeeding at seed 0.",
        ),
    ] = "libero",
    tasks: Annotated[
        str | None,
        typer.Option(
            "--tasks", help="Meta-World: the tasks whose experts to run, as `smva record --tasks` (default: all 50)."
        ),
    ] = None,
    json_out: JsonOption = False,
):
    """Check package pins, headless rendering (EGL, then OSMesa), the orientation of the images the policy
    receives, and the physics: settled LIBERO scenes against the reference poses shipped with smva.
    The physics compares the objects on free joints in the four base suites' scenes: drawers, doors and
    the robot are not compared, nor any LIBERO-PRO scene. Exit code 1 if a check fails (e.g. objects
    drift), 0 otherwise. With --benchmark metaworld: metaworld's, MuJoCo's and lerobot's versions against the
    recorded ones, rendering, and the scripted expert of each task at seed 0 (a task whose expert fails is
    named)."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    from ..evaluation import doctor, sim_check

    if benchmark not in ("libero", "metaworld"):
        raise UserError(f"--benchmark {benchmark!r}: choose libero or metaworld")
    if benchmark == "libero" and tasks is not None:
        raise UserError("--tasks is for --benchmark metaworld (LIBERO's physics check has --quick)")
    if benchmark == "metaworld":
        from ..data.metaworld_demos import parse_tasks

        if quick or any(v is not None for v in (tol_mm, tol_deg, reference)):
            raise UserError("--quick, --tol-mm, --tol-deg and --reference are LIBERO's physics check's")

        chosen = parse_tasks(tasks or "metaworld_mt50")
        scenes = len(chosen)
    else:
        scenes = sum(len(ks) for _, ks in sim_check.scenes_to_settle(not quick))
    with Progress(
        TextColumn("running experts" if benchmark == "metaworld" else "settling scenes"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeRemainingColumn(),
        console=err_console,
        transient=True,
        disable=json_out,
    ) as bar:
        task = bar.add_task("physics", total=scenes)
        opts = {k: v for k, v in (("tol_mm", tol_mm), ("tol_deg", tol_deg)) if v is not None}
        if checks is not None:
            opts["only"] = tuple(csv_list(checks))
        advance = lambda *_: bar.advance(task)
        if benchmark == "metaworld":
            from ..evaluation import metaworld_doctor

            report = metaworld_doctor.run(chosen, advance, **opts)
        else:
            report = doctor.run(full=not quick, reference=reference, progress=advance, **opts)
    if json_out:
        print(json.dumps(report, indent=2))
    else:
        from rich.table import Table

        table = Table(title=f"smva doctor ({report['mode']}, stack {report['fingerprint']})")
        for col in ("check", "status", "detail", "s"):
            table.add_column(col, justify="right" if col == "s" else "left")
        style = {"ok": "green", "warn": "yellow", "fail": "bold red"}
        for c in report["checks"]:
            table.add_row(
                c["name"], f"[{style[c['status']]}]{c['status']}[/]", c["detail"], f"{report['seconds'][c['name']]:.0f}"
            )
        console.print(table)
    raise typer.Exit(0 if report["ok"] else 1)
