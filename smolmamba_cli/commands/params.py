"""`smva params`: trainable and total parameters of B0 and M1 per component, and of every mixer's expert; the
FLOPs of one policy call of each."""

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
    flops: Annotated[
        bool,
        typer.Option(
            "--flops/--no-flops",
            help="Also count the FLOPs of one policy call of each model (a forward without weights: "
            "seconds per model at the paper size).",
        ),
    ] = True,
    json_out: JsonOption = False,
):
    """Count the parameters of B0 and M1 per component, and of every mixer's expert (built on the meta device:
    no weights, no download), and the FLOPs of one policy call of each."""
    from rich.table import Table

    from ..experts.params import expert_counts, expert_flops, reduction

    counts = expert_counts(preset)
    call_flops = expert_flops(preset) if flops else None
    if json_out:
        # Every mixer's model by label, with the table's rows: "components" with trainable, total, layers;
        # then "flops": {label: {prefix, expert, total}} per call.
        print(json.dumps({**counts, **({"flops": call_flops} if call_flops else {})}))
        return
    b0, m1 = counts["B0"], counts["M1"]
    table = Table(title=f"Parameters, {preset} preset (built on the meta device)")
    table.add_column("component")
    table.add_column("layers", justify="right")
    for col in ("B0", "M1", "M1 vs B0"):
        table.add_column(col, justify="right")

    def change(a: int, b: int) -> str:
        return f"{reduction(a, b):+.1f}%" if a else ("new" if b else "")

    none = {"trainable": 0, "total": 0}
    for name in dict.fromkeys([*m1["components"], *b0["components"]]):  # both models' components, in order
        a, b = b0["components"].get(name, {**none, "layers": 0}), m1["components"].get(name, none)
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
    console.print(mixers_table(counts, preset))
    if call_flops:
        console.print(flops_table(call_flops, preset))


def mixers_table(counts: dict, preset: str):
    """One row per mixer: the layers that replace the expert's self-attention layers, and the model's counts."""
    from rich.table import Table

    from ..experts.params import reduction

    b0 = counts["B0"]
    replaced = b0["components"]["self_attn"]["layers"]
    table = Table(title=f"Every mixer, {preset} preset: its blocks in place of the {replaced} self-attention layers")
    for col in ("model", "mixer", "per layer", "trainable", "total", "trainable vs B0"):
        table.add_column(col, justify="left" if col in ("model", "mixer") else "right")
    for label, c in counts.items():
        kind = "self_attn" if c["mixer"] == "attention" else c["mixer"]
        block = c["components"][kind]
        table.add_row(
            label,
            c["mixer"],
            f"{block['total'] // block['layers']:,}" if block["layers"] else "",
            f"{c['trainable']:,}",
            f"{c['total']:,}",
            f"{reduction(b0['trainable'], c['trainable']):+.1f}%",
        )
    return table


def flops_table(flops: dict, preset: str):
    """One row per model: the GFLOPs of one policy call (the VLM prefix, the expert's denoising steps, both)."""
    from rich.table import Table

    from ..experts.params import reduction

    table = Table(title=f"GFLOPs of one policy call (one observation -> one chunk), {preset} preset")
    for col in ("model", "VLM prefix", "expert (all steps)", "total", "expert vs B0"):
        table.add_column(col, justify="left" if col == "model" else "right")
    b0 = flops["B0"]["expert"]
    for label, f in flops.items():
        table.add_row(
            label,
            f"{f['prefix'] / 1e9:,.2f}",
            f"{f['expert'] / 1e9:,.2f}",
            f"{f['total'] / 1e9:,.2f}",
            f"{reduction(b0, f['expert']):+.1f}%",
        )
    return table
