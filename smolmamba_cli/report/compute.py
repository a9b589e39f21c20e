"""What a success rate costs (analysis.compute): the table of `smva stats --compute`, and the accuracy-complexity
frontier figure of `smva plot --frontier` and the report page."""

from __future__ import annotations

from pathlib import Path

from ..analysis.compute import CONTROL_DT, Compute, compute_json, pareto
from .tables import Column, Count, Horizon, Mean, Table, Text

FRONTIER_FILE = "frontier.png"
COMPUTE_FORMATS = ("table", "json", "latex")


def compute_table(c: Compute) -> Table:
    """One section per model, one row per N."""

    def num(x, scale: float = 1.0):
        return None if x is None else Mean(x * scale)

    sections = [
        [
            [
                Text(model),
                Horizon(h),
                Mean(cell.rate),
                Count(cell.n),
                num(cell.calls_per_episode),
                num(cell.gflops_per_call),
                num(cell.gflops_per_episode),
                num(cell.policy_s_per_episode),
                num(cell.latency_ms_p50),
                num(cell.latency_ms_p90),
                None if cell.min_delay_steps is None else Count(cell.min_delay_steps),
                None if cell.realtime is None else Text("yes" if cell.realtime else "no"),
            ]
            for h, cell in hs.items()
        ]
        for model, hs in c.cells.items()
        if hs
    ]
    labels = (
        "SR %",
        "rollouts",
        "calls/ep",
        "GFLOPs/call",
        "GFLOPs/ep",
        "policy s/ep",
        "p50 ms",
        "p90 ms",
        "min d",
        "real-time",
    )
    return Table(
        name="compute",
        title="Success and its cost per model and horizon",
        columns=[Column(Text("model"), numeric=False), Column(Text("N"), numeric=False)]
        + [Column(Text(label)) for label in labels],
        sections=sections,
        notes=[
            "GFLOPs: torch.utils.flop_counter's count of one call (experts.flops); per episode, times its calls.",
            "p50/p90: the median over rollouts of each rollout's median and 90th-percentile call latency.",
            f"min d = ceil(p50 / {CONTROL_DT * 1000:g} ms), LIBERO's control period: the delay this device "
            "imposes; real-time when min d <= N.",
        ],
    )


def show_compute(console, c: Compute, fmt: str, out: Path | None) -> None:
    """`smva stats --compute`: the table, JSON or booktabs LaTeX (COMPUTE_FORMATS)."""
    from ..errors import UserError, param

    if fmt not in COMPUTE_FORMATS:
        raise UserError(f"{param('compute')} writes {', '.join(COMPUTE_FORMATS)}, not {fmt}")
    from .output import _show_tables  # the writer every table analysis of stats shares

    _show_tables(console, [compute_table(c)], fmt, out, lambda: compute_json(c), "smva stats --compute --format latex")


def frontier_points(c: Compute) -> dict[str, list[tuple[int, float, float, bool]]]:
    """{model: [(N, GFLOPs per episode, success %, Pareto-optimal over every model's points)]} for the cells
    with a FLOP count."""
    points = [
        (m, h, cell.gflops_per_episode, cell.rate)
        for m, hs in c.cells.items()
        for h, cell in hs.items()
        if cell.gflops_per_episode is not None
    ]
    best = pareto([(cost, rate) for _m, _h, cost, rate in points])
    out: dict[str, list] = {}
    for (m, h, cost, rate), on in zip(points, best):
        out.setdefault(m, []).append((h, cost, rate, on))
    return out


def frontier_figure(c: Compute):
    """Success against GFLOPs per episode (log x), a line per model through its N points (labelled N=...),
    the Pareto-optimal points ringed. A Figure (matplotlib's object API: no pyplot state)."""
    from matplotlib.figure import Figure

    from ..errors import UserError

    points = frontier_points(c)
    if not points:
        raise UserError("no rollouts with a FLOP count (flops_per_call) in the selection: no frontier to draw")
    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()
    for model, pts in points.items():
        pts = sorted(pts, key=lambda p: p[1])
        (line,) = ax.plot([p[1] for p in pts], [p[2] for p in pts], marker="o", label=model)
        for h, cost, rate, _on in pts:
            ax.annotate(f"N={h}", (cost, rate), textcoords="offset points", xytext=(4, 4), fontsize=7)
    front = [(cost, rate) for pts in points.values() for _h, cost, rate, on in pts if on]
    ax.scatter(
        [p[0] for p in front],
        [p[1] for p in front],
        s=160,
        facecolors="none",
        edgecolors="black",
        label="Pareto-optimal",
        zorder=3,
    )
    ax.set_xscale("log")
    ax.set_xlabel("GFLOPs per episode (log)")
    ax.set_ylabel("success rate (%)")
    ax.set_title("Accuracy-complexity frontier")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def plot_frontier(c: Compute, path: Path) -> Path:
    from ..fileio import save_figure
    from .figures import DPI

    return save_figure(frontier_figure(c), path, DPI)


def compute_section(records, out: Path, models, stats_command: str, plot_command: str, chunk_sizes=None):
    """The report page's section (document.Section): the --compute table and, where the rollouts have FLOP
    counts, the frontier figure, written into `out`; None when no rollout has a compute measurement (the page
    of an older database is unchanged). chunk_sizes: as analysis.compute.compute_cells takes them."""
    from ..analysis.compute import compute_cells
    from .document import Figure, Section

    if not any(r.flops_per_call is not None or r.latency_ms_p50 is not None for r in records):
        return None
    c = compute_cells(records, models, chunk_sizes)
    figures = []
    if frontier_points(c):
        plot_frontier(c, out / FRONTIER_FILE)
        figures.append(
            Figure(FRONTIER_FILE, "Accuracy-complexity frontier: success vs GFLOPs per episode", plot_command)
        )
    return Section("Compute and real-time feasibility", [compute_table(c)], stats_command, figures)
