"""`smva params`: trainable and total parameters of B0 and M1, per component."""

from __future__ import annotations

import json
from typing import Annotated

import typer

from .common import JsonOption, console


def params_cmd(
    preset: Annotated[
        str,
        typer.Option(
            "--preset", help="paper (SmolVLM2-500M architecture, as in the paper) or tiny (the test backbone)."
        ),
    ] = "paper",
    json_out: JsonOption = False,
):
    """Count the parameters of both experts (built on the meta device: no weights, no download)."""
    from rich.table import Table

    from ..experts.params import expert_counts, reduction

    counts = expert_counts(preset)
    if json_out:
        print(json.dumps(counts))  # the table's rows too: per model, "components" with trainable, total, layers
        return
    b0, m1 = counts["B0"], counts["M1"]
    table = Table(title=f"Parameters, {preset} preset (built on the meta device)")
    table.add_column("component")
    table.add_column("layers", justify="right")
    for col in ("B0", "M1", "M1 vs B0"):
        table.add_column(col, justify="right")

    def change(a: int, b: int) -> str:
        return f"{reduction(a, b):+.1f}%" if a else ("new" if b else "")

    for name, a in b0["components"].items():
        b = m1["components"].get(name, {"trainable": 0, "total": 0})
        frozen = a["total"] and not a["trainable"] and not b["trainable"]
        layers = f"{a['layers']} -> {b.get('layers', 0)}" if "layers" in a else ""
        table.add_row(
            name + (" (frozen)" if frozen else ""),
            layers,
            f"{a['total']:,}",
            f"{b['total']:,}",
            change(a["total"], b["total"]),
        )
    for key in ("trainable", "total"):
        table.add_row(
            f"[bold]{key}[/]",
            "",
            f"[bold]{b0[key]:,}[/]",
            f"[bold]{m1[key]:,}[/]",
            f"[bold]{change(b0[key], m1[key])}[/]",
        )
    console.print(table)
    per = []
    for name, c in (
        ("self_attn", b0["components"].get("self_attn")),
        ("mamba", m1["components"].get("mamba")),
        ("cross_attn", b0["components"].get("cross_attn")),
    ):
        if c and c.get("layers"):
            per.append(f"{name} {c['total'] // c['layers']:,}")
    if per:
        console.print("per expert layer: " + ", ".join(per))
