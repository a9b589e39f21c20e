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
    policy: Annotated[
        str,
        typer.Option(
            "--policy",
            help="smolvla (B0, M1 and every mixer), or pi0 / pi05: the grid action mask x mixer and the "
            "parameter-matched control.",
        ),
    ] = "smolvla",
    json_out: JsonOption = False,
):
    """Count the parameters of B0 and M1 per component, and of every mixer's expert (built on the meta device:
    no weights, no download), and the FLOPs of one policy call of each; with --policy pi0|pi05, the pi grid's."""
    from rich.table import Table

    from ..experts.params import expert_counts, expert_flops, reduction

    if policy != "smolvla":
        return pi_grid_cmd(policy, preset, flops, json_out)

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


def pi_grid_cmd(family: str, preset: str, flops: bool, json_out: bool) -> None:
    """`smva params --policy pi0|pi05`: one row per cell of the grid and the matched control."""
    from rich.table import Table

    from ..errors import ParamError
    from ..experts.params import reduction
    from ..experts.pi import PI_FAMILIES
    from ..experts.pi_grid import grid_rows

    if family not in PI_FAMILIES:
        raise ParamError("policy", f"must be one of smolvla, {', '.join(PI_FAMILIES)} (got {family!r})")
    rows = grid_rows(family, preset, flops)
    if json_out:
        print(json.dumps(rows))
        return
    base = rows[0]  # lerobot's model: full mask, no mixer
    table = Table(title=f"The {family} grid, {preset} preset: parameters (meta device) and GFLOPs of one call")
    cols = ["model", "mask", "mixer", "expert + mixer", "vs no mixer", "trainable"]
    cols += ["expert GFLOPs", "vs no mixer", "call GFLOPs"] if flops else []
    for col in cols:
        table.add_column(col, justify="left" if col in ("model", "mask", "mixer") else "right")
    for r in rows:
        mixer = r["mixer"] + (f" ({r['direction']})" if r["direction"] else "")
        cells = [r["label"], r["action_mask"], mixer, f"{r['expert_params']:,}"]
        cells += [f"{reduction(base['expert_params'], r['expert_params']):+.1f}%", f"{r['trainable']:,}"]
        if flops:
            f, b = r["flops"], base["flops"]
            cells += [f"{f['expert'] / 1e9:,.2f}", f"{reduction(b['expert'], f['expert']):+.1f}%"]
            cells += [f"{f['total'] / 1e9:,.2f}"]
        table.add_row(*cells)
    console.print(table)
    console.print(
        f"The last row is the control: the {rows[-1]['mixer']} mixer (position-wise, no temporal mixing) at the "
        "width closest to the causal Mamba blocks' parameters. Not counted above: both Gemmas' vocabulary "
        f"heads, {base['unused_heads']:,} parameters that no forward reads (in trainable and total).",
        highlight=False,
    )
