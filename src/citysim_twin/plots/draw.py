"""Which figures exist (``--what`` names), drawing a selection and writing it:
``<site folder>/plots/*.png`` (+ the CSV tables behind two of them) and
``<site folder>/plot_report.json``, staged so that a failed run changes nothing.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import atomic_write_bytes, atomic_write_text, staged_outputs, write_json
from citysim_twin.plots.figures import (
    Drawn,
    SiteData,
    class_mix_figure,
    fundamental_diagram,
    observed_vs_simulated,
    space_time_figures,
    speed_heatmap,
    trajectory_map,
    turning_counts,
)

log = logging.getLogger(__name__)

PLOTS_DIR = "plots"
REPORT_JSON = "plot_report.json"
FIGURES: dict[str, str] = {
    "map": "accumulated trajectory map over the lane polygons and the network (trajectory_map.png)",
    "heatmap": "mean speed per 1 m cell over the map (speed_heatmap.png)",
    "spacetime": "space-time diagram per lane, colour = speed, signal state at the stop line "
                 "(spacetime_<direction>.png)",
    "flow": "flow-density and speed-flow points from virtual detectors, Edie's definitions "
            "(flow_density.png, flow_density.csv)",
    "turning": "turning-movement counts per 15 min, intersections (turning_counts.png, "
               "turning_counts.csv)",
    "classes": "vehicle class mix (class_mix.png)",
    "compare": "observed vs simulated side by side, when simulated tracks exist "
               "(observed_vs_simulated.png)",
}
"""``--what`` names → what each draws (and its files)."""


def _drawers(data: SiteData) -> dict[str, Callable[[], list[Drawn]]]:
    return {
        "map": lambda: [trajectory_map(data)],
        "heatmap": lambda: [speed_heatmap(data)],
        "spacetime": lambda: space_time_figures(data),
        "flow": lambda: [fundamental_diagram(data)],
        "turning": lambda: [turning_counts(data)],
        "classes": lambda: [class_mix_figure(data)],
        "compare": lambda: [observed_vs_simulated(data)],
    }


def check_what(what: Iterable[str]) -> tuple[str, ...]:
    """The selected figure names in :data:`FIGURES` order (empty: all); unknown names are a
    :class:`~citysim_twin.errors.UserInputError` naming ``--what``."""
    chosen = tuple(dict.fromkeys(what))
    unknown = [w for w in chosen if w not in FIGURES]
    if unknown:
        raise UserInputError(f"--what: unknown figure(s) {', '.join(unknown)}; "
                             f"choose from {', '.join(FIGURES)}")
    return tuple(name for name in FIGURES if not chosen or name in chosen)


def skip_reason(data: SiteData, name: str) -> str | None:
    """Why figure ``name`` cannot be drawn for ``data`` (None: it can)."""
    if not len(data.tracks):
        return "the recording has no rows"
    if name == "turning" and not data.is_intersection:
        return f"turning movements are counted at intersections; {data.source.site} is a {data.kind}"
    if name == "compare" and data.simulated is None:
        return "no simulated tracks: run `replay` into the same --out, or pass --tracks FILE"
    if name in ("spacetime", "flow") and not data.flow_lanes():
        return "no approach or freeway lane carries vehicles"
    return None


@dataclass
class PlotOutcome:
    """``report`` (= ``plot_report.json``), ``paths`` (name → file written), ``drawn`` figures."""

    report: dict
    paths: dict[str, Path]
    drawn: list[Drawn]


def draw(data: SiteData, what: Iterable[str] = ()) -> tuple[list[Drawn], dict[str, str],
                                                             dict[str, float]]:
    """Draw the selected figures: (figures, skipped name → reason, seconds per name)."""
    drawers = _drawers(data)
    drawn: list[Drawn] = []
    skipped: dict[str, str] = {}
    seconds: dict[str, float] = {}
    for name in check_what(what):
        reason = skip_reason(data, name)
        if reason is not None:
            skipped[name] = reason
            log.info("plot %s skipped: %s", name, reason)
            continue
        t0 = time.perf_counter()
        drawn += drawers[name]()
        seconds[name] = round(time.perf_counter() - t0, 3)
        log.info("plot %s: %.2f s", name, seconds[name])
    return drawn, skipped, seconds


def write_plots(data: SiteData, site_folder: str | Path, what: Iterable[str] = (),
                extra: dict | None = None) -> PlotOutcome:
    """Draw and write into ``site_folder``: ``plots/`` (replaced as a whole) and
    ``plot_report.json``. ``extra`` goes into the report (inputs, georeference...)."""
    t0 = time.perf_counter()
    drawn, skipped, seconds = draw(data, what)
    folder = Path(site_folder)
    tables = {d.name: d.table.to_csv(index=False, float_format="%.6g") for d in drawn
              if d.table is not None}
    report = {
        "site": data.source.site, "source": data.source.label, "synthetic": data.source.synthetic,
        "kind": data.kind, "rows": len(data.tracks),
        "vehicles": int(data.tracks["track_id"].nunique()) if len(data.tracks) else 0,
        "figures": [{"name": d.name, "file": f"{PLOTS_DIR}/{d.file}", "title": d.title,
                     "data": d.summary} for d in drawn],
        "tables": {name: f"{PLOTS_DIR}/{name}.csv" for name in sorted(tables)},
        "skipped": skipped, "seconds_per_figure": seconds,
    } | (extra or {})
    report["seconds"] = round(time.perf_counter() - t0, 3)
    with staged_outputs(folder) as stage:
        plots = stage / PLOTS_DIR
        plots.mkdir()
        for d in drawn:
            atomic_write_bytes(plots / d.file, d.png)
        for name, text in tables.items():
            atomic_write_text(plots / f"{name}.csv", text)
        write_json(stage / REPORT_JSON, report)
    paths = {d.name: folder / PLOTS_DIR / d.file for d in drawn}
    paths |= {f"{name}_csv": folder / PLOTS_DIR / f"{name}.csv" for name in tables}
    paths["report"] = folder / REPORT_JSON
    return PlotOutcome(report, paths, drawn)
