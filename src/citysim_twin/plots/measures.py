"""The traffic measures behind the site figures, numpy/pandas only (no matplotlib, no SUMO).

Every function takes a canonical track table (:mod:`citysim_twin.tracks`, site frame, SI) and
returns plain arrays or tables, so the figures draw them and the tests check them:

- :func:`continuous_time`: one clock over all segments (segments laid end to end) [s].
- :func:`lane_axes`: a travel axis per lane polygon (principal axis of the outline, oriented by
  the vehicles' mean heading), so a position becomes a station along the lane [m].
- :func:`raster`: counts and mean speed per square cell (one ``np.bincount`` each).
- :func:`space_time`: (t, station, speed) of every row on one lane.
- :func:`edie`: flow, density and speed per virtual detector and time window by Edie's
  generalised definitions: q = Σ distance / (L·T), k = Σ time / (L·T), v = q / k.
- :func:`turning_movements`: entry leg → exit leg of every vehicle that crosses the junction,
  from its first and last positions seen from the junction centre, counted per 15 min.
- :func:`class_mix`: vehicles per class.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.tracks import VEHICLE_CLASSES, class_from_length

LEGS = ("N", "E", "S", "W")
"""Junction legs in clockwise compass order (the side a vehicle comes from or goes to)."""
TURN_OF_LEG_STEP = {0: "U", 1: "L", 2: "T", 3: "R"}
"""Turn from (exit leg index − entry leg index) mod 4 (right-hand traffic, legs clockwise)."""
MAX_ROW_GAP_S = 0.2
"""Longest gap between two rows of a track still counted as continuous travel [s]."""


# ---- time ----------------------------------------------------------------------------------
def continuous_time(tracks: pd.DataFrame) -> np.ndarray:
    """Time [s] on one clock: each segment starts one frame after the previous one ends."""
    t = tracks["t"].to_numpy(np.float64)
    offsets = segment_offsets(tracks)
    if len(offsets) <= 1:
        return t
    seg = tracks["segment"].to_numpy()
    keys = np.array(sorted(offsets))
    return t + np.array([offsets[int(k)] for k in keys])[np.searchsorted(keys, seg)]


def segment_offsets(tracks: pd.DataFrame) -> dict[int, float]:
    """Offset [s] that :func:`continuous_time` adds to each segment's own clock (the first
    segment keeps its clock; each next one starts one frame after the previous one ends)."""
    t = tracks["t"].to_numpy(np.float64)
    seg = tracks["segment"].to_numpy()
    frame_s = 1.0 / float(tracks.attrs.get("fps", 30.0))
    offsets: dict[int, float] = {}
    previous_end: float | None = None
    for s in np.unique(seg):
        ts = t[seg == s]
        offset = 0.0 if previous_end is None else previous_end + frame_s - float(ts.min())
        offsets[int(s)] = offset
        previous_end = float(ts.max()) + offset
    return offsets


def row_durations(tracks: pd.DataFrame) -> np.ndarray:
    """Time each row stands for [s]: the gap to the track's next row (at most
    :data:`MAX_ROW_GAP_S`; a track's last row: one frame)."""
    t = tracks["t"].to_numpy(np.float64)
    tid = tracks["track_id"].to_numpy()
    frame_s = 1.0 / float(tracks.attrs.get("fps", 30.0))
    dt = np.full(len(t), frame_s)
    if len(t) > 1:
        gap = np.diff(t)
        same = tid[1:] == tid[:-1]
        dt[:-1] = np.where(same & (gap > 0) & (gap <= MAX_ROW_GAP_S), gap, frame_s)
    return dt


# ---- lanes ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class LaneAxis:
    """A lane polygon's travel axis: ``origin`` (upstream end) and unit ``direction`` in site
    metres, ``length`` [m]; ``bearing_deg`` the compass bearing of travel."""

    lane_id: int
    origin: np.ndarray
    direction: np.ndarray
    length: float
    bearing_deg: float

    def station(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Distance along the lane from its upstream end [m]."""
        return (x - self.origin[0]) * self.direction[0] + (y - self.origin[1]) * self.direction[1]

    @property
    def approach(self) -> str:
        """Travel direction: NB, EB, SB or WB."""
        return ("NB", "EB", "SB", "WB")[int(((self.bearing_deg + 45.0) % 360.0) // 90.0)]


def lane_axes(outlines: dict[int, np.ndarray], tracks: pd.DataFrame,
              georef: Georeference) -> dict[int, LaneAxis]:
    """Travel axis of every lane polygon that vehicles use (``outlines``: laneId → (N,2) site m).

    The axis is the outline's principal direction, pointed along the mean heading of the rows
    in the lane; lanes nobody drives are left out.
    """
    lane = tracks["lane_id"].to_numpy()
    heading = tracks["heading"].to_numpy()
    counts = np.bincount(lane[lane >= 0], minlength=max(outlines, default=-1) + 1)
    cos_sum = np.bincount(lane[lane >= 0], weights=np.cos(heading[lane >= 0]),
                          minlength=len(counts))
    sin_sum = np.bincount(lane[lane >= 0], weights=np.sin(heading[lane >= 0]),
                          minlength=len(counts))
    axes: dict[int, LaneAxis] = {}
    for lane_id, outline in sorted(outlines.items()):
        if lane_id >= len(counts) or counts[lane_id] == 0:
            continue
        centred = outline - outline.mean(axis=0)
        _u, _s, vt = np.linalg.svd(centred, full_matrices=False)
        direction = vt[0] / np.linalg.norm(vt[0])
        if direction @ np.array([cos_sum[lane_id], sin_sum[lane_id]]) < 0:
            direction = -direction
        along = outline @ direction
        origin = outline.mean(axis=0) + (along.min() - outline.mean(axis=0) @ direction) * direction
        heading_rad = math.atan2(direction[1], direction[0])
        axes[lane_id] = LaneAxis(lane_id, origin, direction, float(np.ptp(along)),
                                 float(georef.site_heading_to_bearing(heading_rad)))
    return axes


# ---- rasters -------------------------------------------------------------------------------
@dataclass(frozen=True)
class Raster:
    """Counts and mean speed per cell: ``counts`` (ny, nx), ``mean_speed`` (ny, nx) [m/s] (NaN
    where empty), ``extent`` (x0, x1, y0, y1) [m], ``cell_m`` [m]; row 0 is the lowest y."""

    counts: np.ndarray
    mean_speed: np.ndarray
    extent: tuple[float, float, float, float]
    cell_m: float


def raster(x: np.ndarray, y: np.ndarray, speed: np.ndarray,
           extent: tuple[float, float, float, float], cell_m: float) -> Raster:
    """Bin points into ``cell_m`` squares over ``extent`` (points outside are dropped)."""
    x0, x1, y0, y1 = extent
    nx = max(1, math.ceil((x1 - x0) / cell_m))
    ny = max(1, math.ceil((y1 - y0) / cell_m))
    ix = np.floor((np.asarray(x) - x0) / cell_m).astype(np.int64)
    iy = np.floor((np.asarray(y) - y0) / cell_m).astype(np.int64)
    inside = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
    flat = iy[inside] * nx + ix[inside]
    counts = np.bincount(flat, minlength=nx * ny).reshape(ny, nx)
    sums = np.bincount(flat, weights=np.asarray(speed)[inside], minlength=nx * ny).reshape(ny, nx)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return Raster(counts, mean, (x0, x0 + nx * cell_m, y0, y0 + ny * cell_m), cell_m)


# ---- space-time ----------------------------------------------------------------------------
@dataclass(frozen=True)
class SpaceTime:
    """Rows of one lane: time ``t`` [s] (continuous clock), ``station`` [m], ``speed`` [m/s],
    ``track`` ids; sorted by (track, t)."""

    lane_id: int
    t: np.ndarray
    station: np.ndarray
    speed: np.ndarray
    track: np.ndarray

    @property
    def t_range(self) -> tuple[float, float]:
        return (float(self.t.min()), float(self.t.max())) if len(self.t) else (0.0, 0.0)

    @property
    def station_range(self) -> tuple[float, float]:
        if not len(self.station):
            return (0.0, 0.0)
        return float(self.station.min()), float(self.station.max())


def space_time(tracks: pd.DataFrame, time: np.ndarray, axis: LaneAxis,
               rows: np.ndarray | None = None) -> SpaceTime:
    """The rows of ``axis``'s lane (or the given row indices) as a :class:`SpaceTime`."""
    if rows is None:
        rows = np.flatnonzero(tracks["lane_id"].to_numpy() == axis.lane_id)
    x = tracks["x"].to_numpy()[rows]
    y = tracks["y"].to_numpy()[rows]
    return SpaceTime(axis.lane_id, time[rows], axis.station(x, y),
                     tracks["speed"].to_numpy()[rows], tracks["track_id"].to_numpy()[rows])


def rows_by_lane(lane: np.ndarray) -> dict[int, np.ndarray]:
    """Row indices of every laneId ≥ 0, each in table order (one stable sort)."""
    order = np.argsort(lane, kind="stable")
    sorted_lane = lane[order]
    starts = np.flatnonzero(np.r_[True, sorted_lane[1:] != sorted_lane[:-1]])
    ends = np.r_[starts[1:], len(order)]
    return {int(sorted_lane[s]): order[s:e] for s, e in zip(starts, ends, strict=True)
            if sorted_lane[s] >= 0}


# ---- Edie's flow, density, speed -----------------------------------------------------------
@dataclass(frozen=True)
class Detector:
    """A virtual detector: ``[s0, s1)`` [m] of lane ``lane_id``; ``group`` its approach."""

    name: str
    lane_id: int
    s0: float
    s1: float
    group: str

    @property
    def length(self) -> float:
        return self.s1 - self.s0


def detectors(axes: dict[int, LaneAxis], lanes: list[int], spacing_m: float | None
              ) -> list[Detector]:
    """Detectors on ``lanes``: every ``spacing_m`` along each lane (freeways; the last part
    shorter than half a spacing joins its neighbour), or the whole lane (``None``:
    intersection approaches)."""
    out: list[Detector] = []
    for lane_id in lanes:
        axis = axes.get(lane_id)
        if axis is None or axis.length <= 0:
            continue
        if spacing_m is None:
            cuts = [0.0, axis.length]
        else:
            n = max(1, round(axis.length / spacing_m))
            cuts = [min(i * spacing_m, axis.length) for i in range(n)] + [axis.length]
        for i, (s0, s1) in enumerate(zip(cuts[:-1], cuts[1:], strict=True)):
            out.append(Detector(f"lane{lane_id}_{i}", lane_id, s0, s1, axis.approach))
    return out


def edie(tracks: pd.DataFrame, time: np.ndarray, axes: dict[int, LaneAxis],
         dets: list[Detector], window_s: float = 60.0) -> pd.DataFrame:
    """Flow ``q`` [veh/h], density ``k`` [veh/km] and space-mean speed ``v`` [km/h] per detector
    and whole time window of ``window_s`` (Edie: Σ distance and Σ time of all vehicles inside
    the detector's space-time window over its area L·T); ``time`` is the continuous clock."""
    columns = ["detector", "lane_id", "group", "window_start_s", "time_spent_s", "distance_m",
               "q_veh_h", "k_veh_km", "v_km_h"]
    if not dets or not len(tracks):
        return pd.DataFrame(columns=columns)
    lane = tracks["lane_id"].to_numpy()
    x, y = tracks["x"].to_numpy(), tracks["y"].to_numpy()
    dt = row_durations(tracks)
    dist = tracks["speed"].to_numpy() * dt
    t0, t1 = float(time.min()), float(time.max())
    n_win = max(1, int((t1 - t0) // window_s))
    win = np.floor((time - t0) / window_s).astype(np.int64)
    det_of = np.full(len(tracks), -1, np.int64)
    for lane_id, rows in rows_by_lane(lane).items():
        axis = axes.get(lane_id)
        mine = [(i, d) for i, d in enumerate(dets) if d.lane_id == lane_id]
        if axis is None or not mine:
            continue
        s = axis.station(x[rows], y[rows])
        for i, d in mine:
            det_of[rows[(s >= d.s0) & (s < d.s1)]] = i
    keep = (det_of >= 0) & (win < n_win)
    key = det_of[keep] * n_win + win[keep]
    spent = np.bincount(key, weights=dt[keep], minlength=len(dets) * n_win)
    travelled = np.bincount(key, weights=dist[keep], minlength=len(dets) * n_win)
    det_idx, win_idx = np.divmod(np.arange(len(dets) * n_win), n_win)
    area = np.array([d.length for d in dets])[det_idx] * window_s      # [m·s]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = travelled / area * 3600.0
        k = spent / area * 1000.0
        v = np.where(spent > 0, travelled / spent * 3.6, np.nan)
    table = pd.DataFrame({
        "detector": [dets[i].name for i in det_idx],
        "lane_id": [dets[i].lane_id for i in det_idx],
        "group": [dets[i].group for i in det_idx],
        "window_start_s": t0 + win_idx * window_s,
        "time_spent_s": spent, "distance_m": travelled, "q_veh_h": q, "k_veh_km": k, "v_km_h": v,
    })
    return table[columns]


# ---- turning movements ---------------------------------------------------------------------
@dataclass(frozen=True)
class TurningMovements:
    """Vehicles crossing the junction: ``vehicles`` one row each (``track_id``, ``entry``,
    ``exit``, ``turn``, ``t_centre_s``, ``interval``); ``counts`` per (interval, entry, turn);
    ``interval_s`` [s]; ``radius_m`` the distance from the centre that first and last
    positions must reach."""

    vehicles: pd.DataFrame
    counts: pd.DataFrame
    interval_s: float
    radius_m: float


def leg_of(dx: np.ndarray, dy: np.ndarray, georef: Georeference) -> np.ndarray:
    """Leg index (0 N, 1 E, 2 S, 3 W of :data:`LEGS`) of site-frame offsets from the centre."""
    bearing = np.asarray(georef.site_heading_to_bearing(np.arctan2(dy, dx)))
    return (((bearing + 45.0) % 360.0) // 90.0).astype(np.int64)


def turning_movements(tracks: pd.DataFrame, time: np.ndarray, centre: tuple[float, float],
                      georef: Georeference, *, radius_m: float = 20.0,
                      interval_s: float = 900.0) -> TurningMovements:
    """Entry → exit leg of every vehicle whose first and last positions are at least
    ``radius_m`` from ``centre`` on different legs; binned by the time it passes nearest the
    centre (``interval_s``, 15 min)."""
    tid = tracks["track_id"].to_numpy()
    dx = tracks["x"].to_numpy() - centre[0]
    dy = tracks["y"].to_numpy() - centre[1]
    if not len(tid):
        empty = pd.DataFrame(columns=["track_id", "entry", "exit", "turn", "t_centre_s",
                                      "interval"])
        return TurningMovements(empty, empty.head(0), interval_s, radius_m)
    starts = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]])
    ends = np.r_[starts[1:], len(tid)] - 1
    dist = np.hypot(dx, dy)
    nearest = np.array([s + int(np.argmin(dist[s:e + 1])) for s, e in zip(starts, ends,
                                                                          strict=True)])
    entry = leg_of(dx[starts], dy[starts], georef)
    exit_ = leg_of(dx[ends], dy[ends], georef)
    crosses = (dist[starts] >= radius_m) & (dist[ends] >= radius_m) & (entry != exit_)
    t_centre = time[nearest]
    t0 = float(time.min())
    vehicles = pd.DataFrame({
        "track_id": tid[starts][crosses],
        "entry": np.array(LEGS)[entry[crosses]],
        "exit": np.array(LEGS)[exit_[crosses]],
        "turn": [TURN_OF_LEG_STEP[int(s)] for s in (exit_[crosses] - entry[crosses]) % 4],
        "t_centre_s": t_centre[crosses],
        "interval": np.floor((t_centre[crosses] - t0) / interval_s).astype(np.int64),
    })
    counts = (vehicles.groupby(["interval", "entry", "turn"]).size().rename("vehicles")
              .reset_index())
    return TurningMovements(vehicles, counts, interval_s, radius_m)


# ---- vehicle classes -----------------------------------------------------------------------
def vehicle_classes(tracks: pd.DataFrame) -> pd.Series:
    """Class of every vehicle (index ``track_id``): the ``vclass`` column when the table has
    one, else by box length (:func:`citysim_twin.tracks.class_from_length`)."""
    per_track = tracks.groupby("track_id", sort=True)
    if "vclass" in tracks.columns:
        return per_track["vclass"].first().astype(str)
    lengths = per_track["length"].median()
    return pd.Series(class_from_length(lengths.to_numpy()), index=lengths.index, name="vclass")


def class_mix(tracks: pd.DataFrame) -> dict[str, int]:
    """Vehicles per class, canonical classes first (zeros kept), then any others."""
    counts = vehicle_classes(tracks).value_counts()
    out = {c: int(counts.get(c, 0)) for c in VEHICLE_CLASSES}
    out |= {str(c): int(n) for c, n in counts.items() if c not in out}
    return out
