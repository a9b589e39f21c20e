"""`smva record`: demonstrations recorded offline by a benchmark's scripted experts, as a LeRobotDataset."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import console, flag_errors


@flag_errors()
def record_cmd(
    tasks: Annotated[
        str,
        typer.Option(
            "--tasks",
            help="Meta-World task names (e.g. button-press,drawer-close; '-v3' optional) or suites "
            "(metaworld_easy: all its tasks), comma-separated.",
        ),
    ],
    out: Annotated[Path, typer.Option("--out", "-o", help="Dataset directory to create (must not exist).")],
    benchmark: Annotated[
        str, typer.Option("--benchmark", help="Whose experts: metaworld (LIBERO has none; its demos are on the hub).")
    ] = "metaworld",
    episodes: Annotated[int, typer.Option("--episodes", help="Episodes tried per task (failures are dropped).")] = 10,
    seed: Annotated[
        int, typer.Option("--seed", help="Places the objects: each task's episode e has its own scene.")
    ] = 0,
    max_steps: Annotated[
        int | None, typer.Option("--max-steps", help="Step cap per episode (default lerobot-eval's 500).")
    ] = None,
    image_size: Annotated[
        int | None,
        typer.Option(
            "--image-size",
            help="Store the camera resized to SIZExSIZE (default: as rendered, 480x480); smaller trains faster.",
        ),
    ] = None,
):
    """Run the scripted experts in the real simulator and write their successful episodes as a LeRobotDataset
    (camera, 4-value state and action, task text) for `smva train --dataset`."""
    from ..data import metaworld_demos
    from ..errors import UserError

    if benchmark != "metaworld":
        raise UserError(f"--benchmark {benchmark!r}: only metaworld has scripted experts to record")
    chosen = metaworld_demos.parse_tasks(tasks)
    tally = metaworld_demos.record(out, chosen, episodes, seed, max_steps, image_size)
    for name, run in tally.run.items():
        console.print(f"{name}: kept {tally.kept[name]} of {run}")
    console.print(f"kept {sum(tally.kept.values())} of {sum(tally.run.values())} episodes; wrote {out}")
