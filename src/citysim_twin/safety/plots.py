"""Conflict plots (matplotlib, Agg backend, PNG): heatmaps like the CitySim paper's Figures 16–17
and minTTC / minPET distributions like its Figures 12–13. Deterministic bytes for the same input.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.fileio import atomic_write_bytes
from citysim_twin.safety.grid import heat_grid

HEATMAP_TTC = "heatmap_ttc.png"
HEATMAP_PET = "heatmap_pet.png"
DIST_TTC = "dist_min_ttc.png"
DIST_PET = "dist_min_pet.png"


def pyplot():
    """matplotlib.pyplot on the Agg backend (no display needed), imported on first use."""
    import matplotlib  # noqa: PLC0415 (matplotlib: ~0.3 s with pyplot: CLI start-up)

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415 (matplotlib: ~0.3 s with pyplot: CLI start-up)

    return plt


def figure_png(fig) -> bytes:
    """PNG bytes of a figure (no timestamps or version metadata, so bytes are reproducible)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata={"Software": None})
    pyplot().close(fig)
    return buf.getvalue()


def _background(ax, density: np.ndarray, extent) -> None:
    if density.size and density.max() > 0:
        ax.imshow(np.log1p(density), origin="lower", extent=extent, cmap="Greys", alpha=0.55,
                  interpolation="nearest", aspect="equal")


def heatmap_panels(panels: list[tuple[str, np.ndarray, np.ndarray]], density, extent,
                   cell_m: float, title: str, *, cmap="hot_r"):
    """One panel per (label, x, y): conflict counts per cell over the trajectory density."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(panels), figsize=(6.0 * len(panels), 5.0), squeeze=False)
    grids = [heat_grid(x, y, extent, cell_m) for _, x, y in panels]
    vmax = max([g.max() for g in grids] + [1.0])
    for ax, (label, _x, _y), grid in zip(axes[0], panels, grids):
        _background(ax, density, extent)
        shown = np.ma.masked_where(grid == 0, grid)
        im = ax.imshow(shown, origin="lower", extent=extent, cmap=cmap, vmin=0, vmax=vmax,
                       interpolation="nearest", aspect="equal")
        ax.set_title(f"{label} (n = {int(grid.sum())})")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        fig.colorbar(im, ax=ax, shrink=0.8, label=f"conflicts per {cell_m:g} m cell")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def distribution_figure(groups: dict[str, dict[str, np.ndarray]], thresholds, xmax: float,
                        xlabel: str, title: str):
    """One subplot per group; overlaid step histograms of each named sample (finite values)."""
    plt = pyplot()
    n = max(1, len(groups))
    fig, axes = plt.subplots(1, n, figsize=(4.2 * n, 3.6), squeeze=False, sharey=False)
    bins = np.linspace(0.0, xmax, int(round(xmax / 0.25)) + 1)
    for ax, (name, samples) in zip(axes[0], groups.items()):
        for label, values in samples.items():
            v = np.asarray(values, float)
            v = v[np.isfinite(v) & (v <= xmax)]
            ax.hist(v, bins=bins, histtype="step", linewidth=1.5, label=f"{label} (n={len(v)})")
        for t in thresholds:
            ax.axvline(t, color="grey", linestyle=":", linewidth=1)
        ax.set_title(name)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("events")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def _values(ev: pd.DataFrame, col: str) -> np.ndarray:
    return ev[col].to_numpy(np.float64) if col in ev else np.zeros(0)


def ttc_samples(ev: pd.DataFrame, freeway: bool) -> dict[str, np.ndarray]:
    """The minTTC samples plotted for one event type."""
    if freeway and "min_ttc_before_box" in ev and ev["min_ttc_before_box"].notna().any():
        return {"before, box": _values(ev, "min_ttc_before_box"),
                "after, box": _values(ev, "min_ttc_after_box"),
                "before, centre": _values(ev, "min_ttc_before_centre"),
                "after, centre": _values(ev, "min_ttc_after_centre")}
    return {"box": _values(ev, "min_ttc_box"), "centre": _values(ev, "min_ttc_centre")}


def write_plots(analysis, out_dir: Path) -> dict[str, Path]:
    """The four PNGs of ``citysim-twin conflicts`` (atomic writes)."""
    ev, p = analysis.events, analysis.params
    freeway = analysis.kind == "freeway"
    ttc_thr, pet_thr = p.ttc_thresholds_s[len(p.ttc_thresholds_s) // 2], \
        p.pet_thresholds_s[len(p.pet_thresholds_s) // 2]
    tag = " — SYNTHETIC data" if analysis.report.get("synthetic") else ""
    out = {}
    for measure, thr, name, box_xy, centre_xy in (
        ("ttc", ttc_thr, HEATMAP_TTC, ("x", "y"), ("x_ttc_centre", "y_ttc_centre")),
        ("pet", pet_thr, HEATMAP_PET, ("x_pet", "y_pet"), ("x_pet_centre", "y_pet_centre")),
    ):
        box = ev[ev[f"min_{measure}_box"] < thr]
        cen = ev[ev[f"min_{measure}_centre"] < thr]
        label = measure.upper()
        fig = heatmap_panels(
            [(f"box-based {label} < {thr:g} s", box[box_xy[0]], box[box_xy[1]]),
             (f"centre-point {label} < {thr:g} s", cen[centre_xy[0]], cen[centre_xy[1]])],
            analysis.density, analysis.extent, p.heat_cell_m * 2,
            f"{analysis.site}: {label} conflicts{tag}")
        out[f"heatmap_{measure}"] = atomic_write_bytes(out_dir / name, figure_png(fig))
    types = [t for t in analysis.event_types if (ev["event_type"] == t).any()] or \
        list(analysis.event_types)
    groups = {t: ttc_samples(ev[ev["event_type"] == t], freeway) for t in types}
    fig = distribution_figure(groups, p.ttc_thresholds_s, max(p.ttc_thresholds_s), "minTTC [s]",
                              f"{analysis.site}: minimum TTC per event{tag}")
    out["dist_min_ttc"] = atomic_write_bytes(out_dir / DIST_TTC, figure_png(fig))
    groups = {t: {"box": _values(ev[ev["event_type"] == t], "min_pet_box"),
                  "centre": _values(ev[ev["event_type"] == t], "min_pet_centre")} for t in types}
    fig = distribution_figure(groups, p.pet_thresholds_s, max(p.pet_thresholds_s), "minPET [s]",
                              f"{analysis.site}: minimum PET per event{tag}")
    out["dist_min_pet"] = atomic_write_bytes(out_dir / DIST_PET, figure_png(fig))
    return out
