"""One look for every site figure: sizes, fonts, titles that name the source (and say SYNTHETIC),
and the metric map frame (site metres, equal axes, a scale bar and a north arrow taken from the
georeference).

matplotlib comes from :func:`citysim_twin.safety.plots.pyplot` (Agg backend, imported on first
use) and PNG bytes from :func:`citysim_twin.safety.plots.figure_png` (no timestamps: the same
data gives the same bytes).
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from citysim_twin.geo import Georeference
from citysim_twin.safety.plots import figure_png, pyplot

__all__ = ["RC", "FigureSource", "decorate_map", "draw_outlines", "figure_png", "pyplot",
           "site_style"]

RC = {
    "figure.dpi": 100,
    "font.size": 9,
    "axes.titlesize": 10,
    "figure.titlesize": 11,
    "axes.grid": False,
    "axes.spines.top": False,
    "axes.spines.right": False,
    "image.cmap": "viridis",
    "savefig.facecolor": "white",
}
"""The rcParams of every site figure."""
SPEED_CMAP = "turbo"
"""Colour map of speeds (space-time diagram, speed heatmap)."""
NICE_LENGTHS_M = (5, 10, 20, 25, 50, 100, 200, 250, 500, 1000)


@contextmanager
def site_style() -> Iterator[Any]:
    """pyplot (the module, untyped: matplotlib is imported lazily) with :data:`RC` applied for
    the duration of the block."""
    plt = pyplot()
    with plt.rc_context(RC):
        yield plt


@dataclass(frozen=True)
class FigureSource:
    """What a figure shows data of: ``site``, ``label`` (the recording as shown to users),
    ``synthetic`` (SYNTHETIC goes into every title)."""

    site: str
    label: str
    synthetic: bool

    def title(self, what: str) -> str:
        """``"<what>"`` over ``"<site> — <label>"``, with ``" — SYNTHETIC"`` for synthetic data."""
        tag = " — SYNTHETIC" if self.synthetic else ""
        return f"{what}{tag}\n{self.site} — {self.label}"


def scale_bar_length(span_m: float) -> int:
    """A round length [m] of about a fifth of ``span_m``."""
    target = span_m / 5.0
    return min(NICE_LENGTHS_M, key=lambda n: abs(math.log(n / max(target, 1e-9))))


def decorate_map(ax, extent: tuple[float, float, float, float], georef: Georeference) -> None:
    """Site-frame axes: labels in metres, equal aspect, limits ``extent`` (x0, x1, y0, y1), a
    scale bar (bottom left) and a north arrow (top right) from ``georef``."""
    x0, x1, y0, y1 = extent
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m] (site frame)")
    ax.set_ylabel("y [m] (site frame)")
    w, h = x1 - x0, y1 - y0
    bar = scale_bar_length(w)
    bx, by = x0 + 0.04 * w, y0 + 0.05 * h
    ax.plot([bx, bx + bar], [by, by], color="black", linewidth=3, solid_capstyle="butt")
    ax.text(bx + bar / 2, by + 0.015 * h, f"{bar} m", ha="center", va="bottom", fontsize=8)
    north = float(np.asarray(georef.bearing_to_site_heading(0.0)))
    size = 0.07 * min(w, h)
    cx, cy = x1 - 0.06 * w, y1 - 0.08 * h - size / 2
    dx, dy = size * math.cos(north), size * math.sin(north)
    ax.annotate("", xy=(cx + dx / 2, cy + dy / 2), xytext=(cx - dx / 2, cy - dy / 2),
                arrowprops={"arrowstyle": "-|>", "color": "black", "linewidth": 1.5})
    ax.text(cx + 0.75 * dx, cy + 0.75 * dy, "N", ha="center", va="center", fontsize=9,
            fontweight="bold")


def draw_outlines(ax, outlines, *, face: str = "#e8e8e8", edge: str = "#9a9a9a") -> None:
    """Lane polygons (site metres) as filled light-grey outlines under the data."""
    from matplotlib.collections import PolyCollection  # noqa: PLC0415 (matplotlib: loaded with pyplot)

    ax.add_collection(PolyCollection(list(outlines), facecolors=face, edgecolors=edge,
                                     linewidths=0.4, zorder=0))
