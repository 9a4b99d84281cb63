"""The site figures: one function per figure, each returning :class:`Drawn` — the PNG bytes,
a JSON-friendly summary of the data drawn (for ``plot_report.json``) and the data itself (for
tests and users).

Big recordings are drawn without one matplotlib artist per point: the trajectory map, the speed
heatmap and the observed-vs-simulated maps are rasters (``np.bincount`` into square cells →
``imshow``); the space-time diagrams are one ``LineCollection`` per lane of at most
:data:`MAX_SEGMENTS_PER_LANE` segments (every k-th row of each track, its last row always kept).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.io.signals import SignalLog
from citysim_twin.plots.measures import (
    LEGS,
    Detector,
    LaneAxis,
    Raster,
    SpaceTime,
    TurningMovements,
    class_mix,
    continuous_time,
    detectors,
    edie,
    lane_axes,
    raster,
    rows_by_lane,
    space_time,
    turning_movements,
)
from citysim_twin.plots.style import (
    SPEED_CMAP,
    FigureSource,
    decorate_map,
    draw_outlines,
    figure_png,
    site_style,
)
from citysim_twin.safety.lanes import LaneRoles

MAP_CELL_M = 0.25
"""Cell of the accumulated trajectory map [m]."""
SPEED_CELL_M = 1.0
"""Cell of the speed heatmap [m]."""
MIN_ROWS_PER_SPEED_CELL = 3
"""A speed-heatmap cell needs this many rows to be drawn."""
MAX_SEGMENTS_PER_LANE = 20_000
"""Line segments drawn per lane in a space-time diagram (rows are decimated above it)."""
PANEL_TIME_SAMPLES = 800
"""Rows kept per track are at least (time span / 800) apart: about one per pixel column."""
LANES_PER_SPACETIME = 12
"""Panels (lanes) per space-time figure; an approach with more lanes gets more figures."""
DETECTOR_SPACING_M = 50.0
"""Virtual detectors every 50 m along freeway lanes (intersections: one per approach lane)."""
EDIE_WINDOW_S = 60.0
"""Time window of the flow–density points [s]."""
TURN_INTERVAL_S = 900.0
"""Turning-movement count interval [s] (15 min)."""
STATE_COLOURS = {"g": "#2ca02c", "y": "#ffbf00", "r": "#d62728"}
EDIE_METHOD = ("Edie's generalised definitions over space-time windows: q = Σ distance / (L·T), "
               "k = Σ time / (L·T), v = q / k, per virtual detector (length L) and window T")


@dataclass(frozen=True)
class SignalSegment:
    """A segment's signal log and the offset [s] of that segment on the continuous clock."""

    log: SignalLog
    offset_s: float


@dataclass
class SiteData:
    """Everything the figures draw from. ``outlines`` laneId → lane polygon (N,2) [site m];
    ``net_lanes`` the network's lane shapes [site m]; ``centre`` the junction centre [site m];
    ``signals`` per segment; ``simulated`` tracks to set beside the observed (with its label);
    ``rights`` the scenario's right-turn signal rule (``permissive`` / ``with_through``)."""

    tracks: pd.DataFrame
    source: FigureSource
    georef: Georeference
    kind: str
    outlines: dict[int, np.ndarray]
    roles: LaneRoles
    extent: tuple[float, float, float, float]
    centre: tuple[float, float]
    net_lanes: list[np.ndarray] = field(default_factory=list)
    signals: list[SignalSegment] = field(default_factory=list)
    simulated: pd.DataFrame | None = None
    simulated_label: str = ""
    rights: str = "permissive"

    @property
    def is_intersection(self) -> bool:
        return self.kind == "intersection"

    @cached_property
    def time(self) -> np.ndarray:
        """Continuous clock of the observed rows [s]."""
        return continuous_time(self.tracks)

    @cached_property
    def axes(self) -> dict[int, LaneAxis]:
        return lane_axes(self.outlines, self.tracks, self.georef)

    @cached_property
    def lane_rows(self) -> dict[int, np.ndarray]:
        return rows_by_lane(self.tracks["lane_id"].to_numpy())

    @cached_property
    def turning(self) -> TurningMovements:
        return turning_movements(self.tracks, self.time, self.centre, self.georef,
                                 interval_s=TURN_INTERVAL_S)

    def flow_lanes(self) -> list[int]:
        """Lanes with virtual detectors / space-time diagrams: intersection approaches, every
        freeway lane."""
        wanted = ("approach",) if self.is_intersection else ("mainline", "auxiliary", "ramp")
        return [lane for lane in sorted(self.axes) if self.roles.role(lane) in wanted]


@dataclass
class Drawn:
    """One figure: ``name`` (file stem), ``title``, ``png`` bytes, ``summary`` (JSON-friendly,
    into ``plot_report.json``), ``values`` (the data drawn, for tests and callers), ``table``
    (the rows behind it, written as ``<name>.csv``, or None)."""

    name: str
    title: str
    png: bytes
    summary: dict
    values: object = None
    table: pd.DataFrame | None = None

    @property
    def file(self) -> str:
        return f"{self.name}.png"


# ---- maps ----------------------------------------------------------------------------------
def _map_axes(plt, data: SiteData, ncols: int = 1):
    x0, x1, y0, y1 = data.extent
    aspect = (y1 - y0) / max(x1 - x0, 1e-9)
    width = 7.5 * ncols
    fig, axes = plt.subplots(1, ncols, figsize=(width, max(3.5, 7.5 * aspect + 1.2)),
                             squeeze=False, layout="constrained")
    return fig, list(axes[0])


def _base_map(ax, data: SiteData) -> None:
    draw_outlines(ax, data.outlines.values())
    for shape in data.net_lanes:
        ax.plot(shape[:, 0], shape[:, 1], color="#3b6fb6", linewidth=0.5, alpha=0.8, zorder=3)


def _raster_of(tracks: pd.DataFrame, data: SiteData, cell_m: float) -> Raster:
    return raster(tracks["x"].to_numpy(), tracks["y"].to_numpy(), tracks["speed"].to_numpy(),
                  data.extent, cell_m)


def trajectory_map(data: SiteData) -> Drawn:
    """Accumulated trajectories: rows per 0.25 m cell (log colour) over the lane polygons and
    the network's lanes."""
    grid = _raster_of(data.tracks, data, MAP_CELL_M)
    title = data.source.title("Accumulated trajectories")
    with site_style() as plt:
        fig, (ax,) = _map_axes(plt, data)
        _base_map(ax, data)
        shown = np.ma.masked_where(grid.counts == 0, np.log10(np.maximum(grid.counts, 1)))
        im = ax.imshow(shown, origin="lower", extent=grid.extent, cmap="magma_r",
                       interpolation="nearest", zorder=2)
        fig.colorbar(im, ax=ax, shrink=0.8, label=f"log10 rows per {MAP_CELL_M:g} m cell")
        decorate_map(ax, data.extent, data.georef)
        ax.set_title(title)
        png = figure_png(fig)
    summary = {"what": "rows per cell over lane polygons and network lanes",
               "drawn_as": f"raster ({MAP_CELL_M:g} m cells, imshow)",
               "rows": len(data.tracks), "vehicles": int(data.tracks["track_id"].nunique()),
               "cells_occupied": int((grid.counts > 0).sum()),
               "max_rows_per_cell": int(grid.counts.max()) if grid.counts.size else 0,
               "lane_polygons": len(data.outlines), "network_lanes": len(data.net_lanes),
               "extent_m": list(grid.extent)}
    return Drawn("trajectory_map", title, png, summary, grid)


def speed_heatmap(data: SiteData) -> Drawn:
    """Mean speed [km/h] per 1 m cell (cells with ≥ 3 rows) over the lane polygons."""
    grid = _raster_of(data.tracks, data, SPEED_CELL_M)
    kmh = np.ma.masked_where(grid.counts < MIN_ROWS_PER_SPEED_CELL, grid.mean_speed * 3.6)
    title = data.source.title("Mean speed")
    with site_style() as plt:
        fig, (ax,) = _map_axes(plt, data)
        _base_map(ax, data)
        im = ax.imshow(kmh, origin="lower", extent=grid.extent, cmap=SPEED_CMAP,
                       interpolation="nearest", zorder=2)
        fig.colorbar(im, ax=ax, shrink=0.8, label=f"mean speed [km/h] per {SPEED_CELL_M:g} m cell")
        decorate_map(ax, data.extent, data.georef)
        ax.set_title(title)
        png = figure_png(fig)
    values = kmh.compressed()
    summary = {"what": "mean speed per cell", "unit": "km/h",
               "drawn_as": f"raster ({SPEED_CELL_M:g} m cells, ≥ {MIN_ROWS_PER_SPEED_CELL} rows)",
               "cells": int(values.size),
               "speed_km_h": _stats(values)}
    return Drawn("speed_heatmap", title, png, summary, grid)


# ---- space-time ----------------------------------------------------------------------------
def decimated_segments(st: SpaceTime, max_segments: int = MAX_SEGMENTS_PER_LANE,
                       min_step_s: float = 0.0) -> tuple[np.ndarray, np.ndarray, int]:
    """((m, 2, 2) line segments in (t, station), (m,) speed [m/s] at each start, step k): every
    k-th row of each track (and its last), joined where consecutive kept rows are close in
    time. k keeps the segments ≤ ``max_segments`` and the kept rows ≥ ``min_step_s`` apart."""
    n = len(st.t)
    if n < 2:
        return np.empty((0, 2, 2)), np.empty(0), 1
    row_s = float(np.median(np.diff(st.t[: min(n, 1000)]))) if n > 1 else 0.0
    by_time = round(min_step_s / row_s) if row_s > 0 else 1
    k = max(1, math.ceil(n / max_segments), by_time)
    first = np.r_[True, st.track[1:] != st.track[:-1]]
    last = np.r_[st.track[1:] != st.track[:-1], True]
    starts = np.flatnonzero(first)
    index_in_track = np.arange(n) - np.repeat(starts, np.diff(np.r_[starts, n]))
    keep = np.flatnonzero((index_in_track % k == 0) | last)
    t, s, v, trk = st.t[keep], st.station[keep], st.speed[keep], st.track[keep]
    joined = (trk[1:] == trk[:-1]) & (np.diff(t) <= 0.2 * k + 0.05)
    seg = np.stack([np.c_[t[:-1], s[:-1]], np.c_[t[1:], s[1:]]], axis=1)[joined]
    return seg, v[:-1][joined], k


def lane_movement(data: SiteData, lane_id: int) -> str | None:
    """Signal movement of an approach lane (``SBL``, ``NBT``…): travel direction + the turn most
    of its crossing vehicles make; None when unknown."""
    axis = data.axes[lane_id]
    rows = data.lane_rows.get(lane_id)
    if rows is None:
        return None
    vehicles = data.turning.vehicles
    ids = np.unique(data.tracks["track_id"].to_numpy()[rows])
    turns = vehicles.loc[vehicles["track_id"].isin(ids), "turn"]
    if turns.empty:
        return None
    return axis.approach + str(turns.value_counts().idxmax())


def inbound(data: SiteData, axis: LaneAxis) -> bool:
    """True when the lane runs towards the junction centre (its downstream end, the stop line,
    is nearer the centre than its upstream end)."""
    centre = np.asarray(data.centre)
    end = axis.origin + axis.length * axis.direction
    return bool(np.linalg.norm(end - centre) < np.linalg.norm(axis.origin - centre))


def signal_intervals(data: SiteData, movement: str | None
                     ) -> list[tuple[float, float, str]]:
    """(start [s], duration [s], state) of ``movement`` on the continuous clock; right turns
    follow the through column with ``rights = "with_through"`` and are not drawn otherwise."""
    if movement is None or not data.signals:
        return []
    column = movement
    if movement.endswith("R"):
        if data.rights != "with_through":
            return []
        column = movement[:-1] + "T"
    out: list[tuple[float, float, str]] = []
    for seg in data.signals:
        if column not in seg.log.movements:
            continue
        j = seg.log.movements.index(column)
        starts = seg.log.start_frame / seg.log.fps + seg.offset_s
        out += [(float(a), float(d), str(s)) for a, d, s in
                zip(starts, seg.log.duration_s, seg.log.states[:, j], strict=True)]
    return out


def space_time_figures(data: SiteData) -> list[Drawn]:
    """Space-time diagrams (time vs distance along the lane, colour = speed), one panel per lane,
    one figure per travel direction (and per :data:`LANES_PER_SPACETIME` lanes), with the
    lane's signal state drawn along its stop line (the lane's downstream end)."""
    lanes = data.flow_lanes()
    by_direction: dict[str, list[int]] = {}
    for lane in lanes:
        by_direction.setdefault(data.axes[lane].approach, []).append(lane)
    out: list[Drawn] = []
    t_all = data.time
    for direction, group in sorted(by_direction.items()):
        for part in range(0, len(group), LANES_PER_SPACETIME):
            chunk = group[part:part + LANES_PER_SPACETIME]
            suffix = "" if len(group) <= LANES_PER_SPACETIME else f"_{part // LANES_PER_SPACETIME + 1}"
            out.append(_space_time_figure(data, direction, chunk, t_all, suffix))
    return out


def _space_time_figure(data: SiteData, direction: str, lanes: list[int], t_all: np.ndarray,
                       suffix: str) -> Drawn:
    from matplotlib.collections import LineCollection  # noqa: PLC0415 (matplotlib: loaded with pyplot)
    from matplotlib.colors import Normalize  # noqa: PLC0415 (matplotlib: loaded with pyplot)

    title = data.source.title(f"Space-time diagram, {direction} lanes")
    ncols = min(3, len(lanes))
    nrows = math.ceil(len(lanes) / ncols)
    vmax = max(float(np.nanpercentile(data.tracks["speed"].to_numpy(), 99.5)) * 3.6, 1.0) \
        if len(data.tracks) else 1.0
    norm = Normalize(0.0, vmax)
    t0, t1 = (float(t_all.min()), float(t_all.max())) if len(t_all) else (0.0, 1.0)
    lanes_summary: dict[str, dict] = {}
    values: dict[int, SpaceTime] = {}
    with site_style() as plt:
        fig, axes = plt.subplots(nrows, ncols, figsize=(4.6 * ncols + 1.2, 2.6 * nrows + 1.0),
                                 squeeze=False, sharex=True)
        # fixed margins: constrained layout's text measuring dominates big panel grids
        fig.subplots_adjust(left=0.9 / (4.6 * ncols + 1.2), right=1.0 - 1.6 / (4.6 * ncols + 1.2),
                            bottom=0.6 / (2.6 * nrows + 1.0), top=1.0 - 0.8 / (2.6 * nrows + 1.0),
                            wspace=0.25, hspace=0.35)
        for ax, lane in zip(axes.flat, lanes, strict=False):
            axis = data.axes[lane]
            st = space_time(data.tracks, t_all, axis, data.lane_rows.get(lane))
            values[lane] = st
            seg, speed, k = decimated_segments(st, min_step_s=(t1 - t0) / PANEL_TIME_SAMPLES)
            ax.add_collection(LineCollection(list(seg), array=speed * 3.6, cmap=SPEED_CMAP, norm=norm,
                                             linewidths=0.6))
            movement = lane_movement(data, lane) if data.is_intersection else None
            states = signal_intervals(data, movement) if inbound(data, axis) else []
            bar = 0.035 * max(axis.length, 1.0)
            for state in ("r", "y", "g"):
                spans = [(a, d) for a, d, s in states if s == state]
                if spans:
                    ax.broken_barh(spans, (axis.length, bar), facecolors=STATE_COLOURS[state],
                                   zorder=4)
            ax.set_xlim(t0, t1)
            ax.set_ylim(min(0.0, st.station_range[0]), max(axis.length + bar, st.station_range[1]))
            label = f"lane {lane}" + (f" ({movement})" if movement else "")
            ax.set_title(label, fontsize=9)
            if ax.get_subplotspec().is_last_row() or ax is axes.flat[len(lanes) - 1]:
                ax.set_xlabel("time [s]")
                ax.tick_params(labelbottom=True)
            if ax.get_subplotspec().is_first_col():
                ax.set_ylabel("distance along lane [m]")
            lanes_summary[str(lane)] = {
                "rows": len(st.t), "vehicles": int(np.unique(st.track).size),
                "t_range_s": list(st.t_range), "station_range_m": list(st.station_range),
                "lane_length_m": axis.length, "segments_drawn": len(seg), "every_kth_row": k,
                "movement": movement, "signal_events_drawn": len(states),
            }
        for ax in list(axes.flat)[len(lanes):]:
            ax.set_visible(False)
        sm = plt.cm.ScalarMappable(norm=norm, cmap=SPEED_CMAP)
        cax = fig.add_axes((1.0 - 1.2 / (4.6 * ncols + 1.2), 0.15, 0.15 / (4.6 * ncols + 1.2),
                            0.7))
        fig.colorbar(sm, cax=cax, label="speed [km/h]")
        fig.suptitle(title + (" (stop-line bar: signal state)" if data.signals else ""))
        png = figure_png(fig)
    summary = {"what": f"time vs distance along each {direction} lane, colour = speed",
               "drawn_as": f"LineCollection per lane, ≤ {MAX_SEGMENTS_PER_LANE} segments "
                           "(every k-th row of each track)",
               "direction": direction, "lanes": lanes_summary}
    return Drawn(f"spacetime_{direction}{suffix}", title, png, summary, values)


# ---- flow, density, speed ------------------------------------------------------------------
def detector_layout(data: SiteData) -> list[Detector]:
    """Virtual detectors: every 50 m on freeway lanes, one per approach lane at intersections."""
    spacing = None if data.is_intersection else DETECTOR_SPACING_M
    return detectors(data.axes, data.flow_lanes(), spacing)


def fundamental_diagram(data: SiteData) -> Drawn:
    """Flow–density and speed–flow points of every detector and 60 s window (Edie)."""
    dets = detector_layout(data)
    table = edie(data.tracks, data.time, data.axes, dets, EDIE_WINDOW_S)
    used = table[table["time_spent_s"] > 0]
    title = data.source.title("Flow–density and speed–flow")
    with site_style() as plt:
        fig, (ax_qk, ax_vq) = plt.subplots(1, 2, figsize=(11.0, 4.6), layout="constrained")
        for group, rows in used.groupby("group", sort=True):
            ax_qk.scatter(rows["k_veh_km"], rows["q_veh_h"], s=9, alpha=0.7, label=str(group))
            ax_vq.scatter(rows["q_veh_h"], rows["v_km_h"], s=9, alpha=0.7, label=str(group))
        ax_qk.set_xlabel("density k [veh/km per lane]")
        ax_qk.set_ylabel("flow q [veh/h per lane]")
        ax_vq.set_xlabel("flow q [veh/h per lane]")
        ax_vq.set_ylabel("space-mean speed v [km/h]")
        for ax in (ax_qk, ax_vq):
            ax.set_xlim(left=0)
            ax.set_ylim(bottom=0)
            if not used.empty:
                ax.legend(title="travel direction", fontsize=8)
        where = "one detector per approach lane" if data.is_intersection else \
            f"detectors every {DETECTOR_SPACING_M:g} m per lane"
        fig.suptitle(f"{title}\nEdie's definitions, {where}, {EDIE_WINDOW_S:g} s windows",
                     fontsize=10)
        png = figure_png(fig)
    summary = {"what": "flow–density and speed–flow points per detector and window",
               "method": EDIE_METHOD, "window_s": EDIE_WINDOW_S,
               "detector_spacing_m": None if data.is_intersection else DETECTOR_SPACING_M,
               "detectors": len(dets), "points": len(used),
               "q_veh_h": _stats(used["q_veh_h"].to_numpy()),
               "k_veh_km": _stats(used["k_veh_km"].to_numpy()),
               "v_km_h": _stats(used["v_km_h"].to_numpy())}
    return Drawn("flow_density", title, png, summary, table, table)


# ---- turning movements ---------------------------------------------------------------------
def turning_counts(data: SiteData) -> Drawn:
    """Vehicles per movement (entry leg → turn) and 15-min interval, as grouped bars."""
    tm = data.turning
    movements = [f"{leg}-{turn}" for leg in LEGS for turn in ("L", "T", "R", "U")]
    counts = tm.counts.assign(movement=tm.counts["entry"] + "-" + tm.counts["turn"])
    pivot = counts.pivot_table(index="movement", columns="interval", values="vehicles",
                               aggfunc="sum", fill_value=0)
    pivot = pivot.reindex([m for m in movements if m in pivot.index])
    title = data.source.title("Turning movements per 15 min")
    with site_style() as plt:
        fig, ax = plt.subplots(figsize=(max(6.0, 0.7 * len(pivot) + 2.0), 4.2),
                               layout="constrained")
        n_int = max(1, pivot.shape[1])
        width = 0.8 / n_int
        xs = np.arange(len(pivot))
        for j, interval in enumerate(pivot.columns):
            start = int(interval) * tm.interval_s / 60.0
            ax.bar(xs + (j - (n_int - 1) / 2) * width, pivot[interval].to_numpy(), width,
                   label=f"{start:g}–{start + tm.interval_s / 60.0:g} min")
        ax.set_xticks(xs, [m.replace("-", " → ") for m in pivot.index])
        ax.set_xlabel("movement (entry leg → turn: L left, T through, R right)")
        ax.set_ylabel("vehicles")
        if len(pivot.columns):
            ax.legend(title="interval", fontsize=8)
        ax.set_title(title)
        png = figure_png(fig)
    by_movement = {m: int(pivot.loc[m].sum()) for m in pivot.index}
    summary = {"what": "vehicles per movement and 15-min interval",
               "method": f"entry/exit leg from the first/last position seen from the junction "
                         f"centre (both ≥ {tm.radius_m:g} m from it, on different legs); "
                         "interval of the moment nearest the centre",
               "vehicles_crossing": len(tm.vehicles), "by_movement": by_movement,
               "intervals": int(pivot.shape[1]), "interval_s": tm.interval_s}
    return Drawn("turning_counts", title, png, summary, tm, tm.vehicles)


# ---- classes -------------------------------------------------------------------------------
def class_mix_figure(data: SiteData) -> Drawn:
    """Vehicles per class (bars with shares)."""
    mix = class_mix(data.tracks)
    total = max(1, sum(mix.values()))
    how = "vclass column" if "vclass" in data.tracks.columns else "box length"
    title = data.source.title("Vehicle class mix")
    with site_style() as plt:
        fig, ax = plt.subplots(figsize=(6.0, 3.8), layout="constrained")
        bars = ax.bar(list(mix), list(mix.values()), color="#4c72b0")
        for bar, n in zip(bars, mix.values(), strict=True):
            ax.annotate(f"{n} ({100.0 * n / total:.1f} %)", (bar.get_x() + bar.get_width() / 2,
                        bar.get_height()), ha="center", va="bottom", fontsize=8)
        ax.set_xlabel(f"vehicle class (from the {how})")
        ax.set_ylabel("vehicles")
        ax.set_title(title)
        png = figure_png(fig)
    summary = {"what": "vehicles per class", "classified_by": how, "vehicles": mix}
    return Drawn("class_mix", title, png, summary, mix)


# ---- observed vs simulated -----------------------------------------------------------------
def observed_vs_simulated(data: SiteData) -> Drawn:
    """Trajectory maps of observed and simulated tracks on one colour scale, and their speed
    distributions."""
    sim = data.simulated
    if sim is None:
        raise ValueError("observed_vs_simulated needs simulated tracks")
    obs_grid = _raster_of(data.tracks, data, 2 * MAP_CELL_M)
    sim_grid = _raster_of(sim, data, 2 * MAP_CELL_M)
    vmax = float(np.log10(max(obs_grid.counts.max(initial=1), sim_grid.counts.max(initial=1))))
    title = data.source.title("Observed vs simulated") + f"  vs  {data.simulated_label}"
    with site_style() as plt:
        fig, axes = plt.subplots(1, 3, figsize=(17.0, 5.2),
                                 gridspec_kw={"width_ratios": [1.0, 1.0, 0.8]},
                                 layout="constrained")
        for ax, grid, name in ((axes[0], obs_grid, "observed"), (axes[1], sim_grid, "simulated")):
            _base_map(ax, data)
            shown = np.ma.masked_where(grid.counts == 0, np.log10(np.maximum(grid.counts, 1)))
            ax.imshow(shown, origin="lower", extent=grid.extent, cmap="magma_r", vmin=0,
                      vmax=max(vmax, 1e-9), interpolation="nearest", zorder=2)
            decorate_map(ax, data.extent, data.georef)
            ax.set_title(f"{name}: {int(grid.counts.sum())} rows (log10 per "
                         f"{2 * MAP_CELL_M:g} m cell)")
        bins = np.linspace(0.0, max(1.0, float(np.nanmax(np.r_[data.tracks["speed"], sim["speed"],
                                                                0.0])) * 3.6), 41)
        for frame, name in ((data.tracks, "observed"), (sim, "simulated")):
            axes[2].hist(frame["speed"].to_numpy() * 3.6, bins=bins, density=True,
                         histtype="step", linewidth=1.5, label=name)
        axes[2].set_xlabel("speed [km/h]")
        axes[2].set_ylabel("share of rows per km/h")
        axes[2].legend()
        axes[2].set_title("speed distribution (all rows)")
        fig.suptitle(title)
        png = figure_png(fig)

    def side(frame: pd.DataFrame) -> dict:
        return {"rows": len(frame), "vehicles": int(frame["track_id"].nunique()),
                "speed_km_h": _stats(frame["speed"].to_numpy() * 3.6)}

    summary = {"what": "trajectory maps side by side and speed distributions",
               "drawn_as": f"rasters ({2 * MAP_CELL_M:g} m cells, one colour scale)",
               "observed": side(data.tracks), "simulated": side(sim),
               "simulated_source": data.simulated_label}
    return Drawn("observed_vs_simulated", title, png, summary, (obs_grid, sim_grid))


def _stats(values: np.ndarray) -> dict:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if not v.size:
        return {"n": 0}
    return {"n": int(v.size), "min": float(v.min()), "mean": float(v.mean()),
            "max": float(v.max())}
