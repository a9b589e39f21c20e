"""Layout checks of a matplotlib figure, drawn with the Agg canvas (the one smva saves PNGs with)."""

from itertools import combinations

from matplotlib.backends.backend_agg import FigureCanvasAgg


def overlapping_tick_labels(fig) -> list[tuple[str, str]]:
    """Pairs of visible, non-empty tick labels (major or minor) of one axis of `fig` whose drawn boxes overlap."""
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    renderer = canvas.get_renderer()
    out = []
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            labels = [
                t
                for t in axis.get_ticklabels(minor=False) + axis.get_ticklabels(minor=True)
                if t.get_visible() and t.get_text().strip()
            ]
            boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in labels]
            # Touching edges are no overlap: only a positive shared area is.
            out += [(a, b) for (a, ea), (b, eb) in combinations(boxes, 2) if _shared_area(ea, eb) > 0]
    return out


def _shared_area(a, b) -> float:
    w = min(a.x1, b.x1) - max(a.x0, b.x0)
    h = min(a.y1, b.y1) - max(a.y0, b.y0)
    return max(w, 0) * max(h, 0)
