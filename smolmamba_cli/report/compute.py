"""What a success rate costs (analysis.compute): the table of `smva stats --compute`, and the accuracy-complexity
frontier figure of `smva plot --frontier` and the report page."""

from __future__ import annotations

from pathlib import Path

from ..analysis.compute import DELAY_QUANTILE, Compute, compute_json, pareto
from .tables import Column, Count, Horizon, Mean, Table, Text

FRONTIER_FILE = "frontier.png"
COMPUTE_FORMATS = ("table", "json", "latex")


def compute_table(c: Compute) -> Table:
    """One section per model, one row per N and layout: the outcome and FLOP columns on an N's first row (they
    pool over layouts), the latency columns on each layout's own."""

    def num(x, scale: float = 1.0):
        return None if x is None else Mean(x * scale)

    def verdict(ok: bool | None):
        return Text("unknown" if ok is None else "yes" if ok else "no")

    def rows(model: str, h: int, cell) -> list:
        pooled = [
            Mean(cell.rate),
            Count(cell.n),
            num(cell.calls_per_episode),
            num(cell.gflops_per_call),
            num(cell.gflops_per_step),
            num(cell.gflops_per_episode),
        ]
        out = []
        for i, (layout, lat) in enumerate(cell.latency.items()):
            out.append(
                [Text(model if not out else ""), Horizon(h)]
                + (pooled if i == 0 else [None] * len(pooled))
                + [
                    Text(layout),
                    num(lat.rows_per_call),
                    num(lat.cold_ms),
                    num(lat.p50_ms),
                    num(lat.p90_ms),
                    num(lat.p99_ms),
                    None if lat.min_delay_steps is None else Count(lat.min_delay_steps),
                    verdict(lat.realtime),
                ]
            )
        return out

    sections = []
    for model, hs in c.cells.items():
        section = [row for h, cell in hs.items() for row in rows(model, h, cell)]
        if section:
            sections.append(section)
    labels = (
        "SR %",
        "rollouts",
        "calls/ep",
        "GFLOPs/call",
        "GFLOPs/step",
        "GFLOPs/ep*",
    )
    latency_labels = ("rows/call", "cold ms", "p50 ms", "p90 ms", "p99 ms", "min d", "real-time")
    return Table(
        name="compute",
        title="Success and its cost per model and horizon",
        columns=[Column(Text("model"), numeric=False), Column(Text("N"), numeric=False)]
        + [Column(Text(label)) for label in labels]
        + [Column(Text("layout"), numeric=False)]
        + [Column(Text(label)) for label in latency_labels],
        sections=sections,
        notes=[
            "GFLOPs: torch.utils.flop_counter's count of one call (experts.flops); per step: calls x FLOPs / control "
            "steps, the cost of running the policy. *Per episode mixes cost and success: successful episodes stop "
            "early and make fewer calls, so it reads lower for the more successful model.",
            "layout: the processes and torch threads that computed the calls; latencies depend on it and are never "
            "pooled across layouts (outcomes and FLOPs are). rows/call: the mean rows of the calls' batches.",
            "p50/p90/p99: over every warm call of the layout's rollouts; cold: the median untimed first call of a "
            "policy, apart.",
            f"min d = ceil(p{DELAY_QUANTILE} / the control period: 50 ms on LIBERO, 12.5 ms on Meta-World): the "
            "delay this device imposes on nearly every chunk; real-time when min d <= N and min d + N <= the chunk "
            "size, unknown where the run records no chunk size.",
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
    """{model: [(N, GFLOPs per control step, success %, Pareto-optimal over every model's points)]} for the cells
    with a FLOP count. Per step, not per episode: a successful episode stops early, so per episode the cost
    axis would reward success (analysis.compute)."""
    points = [
        (m, h, cell.gflops_per_step, cell.rate)
        for m, hs in c.cells.items()
        for h, cell in hs.items()
        if cell.gflops_per_step is not None
    ]
    best = pareto([(cost, rate) for _m, _h, cost, rate in points])
    out: dict[str, list] = {}
    for (m, h, cost, rate), on in zip(points, best):
        out.setdefault(m, []).append((h, cost, rate, on))
    return out


def frontier_figure(c: Compute):
    """Success against GFLOPs per control step (log x), a line per model through its N points (labelled N=...),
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
    _label_log_axis(ax.xaxis, ax.get_xlim())
    ax.set_xlabel("GFLOPs per control step (log)")
    ax.set_ylabel("success rate (%)")
    ax.set_title("Accuracy-complexity frontier")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _label_log_axis(axis, limits: tuple[float, float]) -> None:
    """Plain labels (0.3, 5, 60) at 1-2-5 steps of each decade and none on the minor ticks: matplotlib's
    default labels every minor tick of a log axis that spans less than a decade, and they overlap. An axis
    too narrow for two 1-2-5 ticks gets evenly spaced ones instead (MaxNLocator)."""
    from matplotlib.ticker import FuncFormatter, LogLocator, MaxNLocator, NullFormatter

    axis.set_major_locator(LogLocator(base=10, subs=(1.0, 2.0, 5.0)))
    axis.set_major_formatter(FuncFormatter(lambda value, _pos: f"{value:g}"))
    axis.set_minor_formatter(NullFormatter())
    lo, hi = limits
    if sum(lo <= t <= hi for t in axis.get_majorticklocs()) < 2:
        axis.set_major_locator(MaxNLocator(4))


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

    if not any(r.flops_per_call is not None or r.call_ms is not None for r in records):
        return None
    c = compute_cells(records, models, chunk_sizes)
    figures = []
    if frontier_points(c):
        plot_frontier(c, out / FRONTIER_FILE)
        figures.append(
            Figure(FRONTIER_FILE, "Accuracy-complexity frontier: success vs GFLOPs per control step", plot_command)
        )
    return Section("Compute and real-time feasibility", [compute_table(c)], stats_command, figures)
