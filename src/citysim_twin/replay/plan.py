"""Replay plan: matched observed tracks resampled onto SUMO's step grid, ready to stream.

Pure numpy/pandas (no SUMO): turns a canonical track table plus map-matching results into

* one :class:`PlannedVehicle` per matched vehicle (route, size, mode, entry state), and
* flat per-step arrays of poses in SUMO coordinates (front bumper, navigational angle, edge and
  lane hints) sorted by step, so the replay loop only slices lists.

SUMO keeps time in whole milliseconds, so 1/30 s cannot be its step; the data are resampled
explicitly every ``step_frames`` frames (default 3 → 0.1 s at 30 fps). The grid is anchored at
frame 0: data time ``t = frame / fps`` is always a multiple of the step. Gaps inside a track are
filled by linear interpolation (reported); samples are never extrapolated.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from citysim_twin import tracks as tr
from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference, wrap_angle
from citysim_twin.replay.mapmatch import LaneIndex, VehicleMatch

log = logging.getLogger(__name__)

EXACT = "exact"
MODEL = "model"


def step_length_s(step_frames: int, fps: float) -> float:
    """SUMO step [s] for one step every ``step_frames`` frames; must be whole milliseconds."""
    if step_frames < 1:
        raise UserInputError(f"--step-frames must be at least 1, got {step_frames}")
    ms = step_frames / fps * 1000.0
    if abs(ms - round(ms)) > 1e-6:
        good = [k for k in range(1, 31) if abs(k / fps * 1000 - round(k / fps * 1000)) < 1e-6]
        raise UserInputError(
            f"--step-frames {step_frames} at {fps:g} fps gives a step of {ms:.4f} ms, but SUMO "
            f"counts time in whole milliseconds; use one of {good[:6]} (explicit resampling)"
        )
    return round(ms) / 1000.0


@dataclass
class PlannedVehicle:
    """One vehicle of the plan. Times [s] are data times; lengths [m]."""

    vid: str  # SUMO vehicle id (str(track_id))
    track_id: int
    car_id: int
    segment: int
    route: list[str]
    length: float
    width: float
    mode: str  # EXACT or MODEL
    first_step: int
    last_step: int
    vclass: str = "passenger"
    depart_lane: int = 0
    depart_pos: float = 0.0
    depart_speed: float = 0.0
    depart_time: float = 0.0
    observed_distance_m: float = 0.0  # path length of the front bumper, entry → exit
    observed_duration_s: float = 0.0
    interpolated_samples: int = 0


@dataclass
class ReplayPlan:
    """Everything the replay loop needs, sorted by step."""

    step_length: float  # [s]
    step_frames: int
    fps: float
    begin_step: int  # data step index of the first row (data time = step * step_length)
    n_steps: int
    vehicles: list[PlannedVehicle]
    # per pose row (exact vehicles only), sorted by (step, vehicle):
    row_step: np.ndarray
    row_vehicle: np.ndarray  # index into ``vehicles``
    row_x: np.ndarray  # SUMO front bumper [m]
    row_y: np.ndarray
    row_angle: np.ndarray  # [deg] navigational
    row_lane: np.ndarray  # lane idx (LaneIndex) of the hint
    obs: pd.DataFrame  # resampled observed rows of ALL planned vehicles (site frame + lane)
    step_start: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    """Row offsets per step (n_steps + 1 entries); computed from ``row_step`` when left empty."""
    lane_ids: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if len(self.step_start) == 0:
            rel = self.row_step - self.begin_step
            self.step_start = np.searchsorted(rel, np.arange(self.n_steps + 1))

    @property
    def data_begin_time(self) -> float:
        return self.begin_step * self.step_length


def _vehicle_bounds(tid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start/end (exclusive) row of each vehicle in a table sorted by vehicle."""
    cut = np.flatnonzero(tid[1:] != tid[:-1]) + 1
    return np.r_[0, cut], np.r_[cut, len(tid)]


def resample_tracks(tracks: pd.DataFrame, step_frames: int) -> pd.DataFrame:
    """A canonical table on the step grid ``frame % step_frames == 0``, gaps interpolated.

    Vectorised over all vehicles: float columns are interpolated linearly between the samples
    around each grid frame (``heading`` along the shorter arc), other columns take the previous
    sample's value; no grid frame outside a vehicle's observed span is made up. Column
    ``interpolated`` marks the filled rows; ``t`` is recomputed from ``frame`` when the table's
    ``attrs["fps"]`` is known. The table must be sorted by (segment, track_id, frame).
    """
    tid = tracks["track_id"].to_numpy()
    frame = tracks["frame"].to_numpy(np.int64)
    if len(tid) == 0:
        return tracks.assign(interpolated=np.zeros(0, bool))
    start, end = _vehicle_bounds(tid)
    f0 = -(-frame[start] // step_frames) * step_frames  # ceil to the grid
    n = np.maximum((frame[end - 1] - f0) // step_frames + 1, 0)
    veh = np.repeat(np.arange(len(start)), n)
    offset = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    grid = f0[veh] + offset * step_frames
    # global key: vehicle rank and frame, increasing through the sorted table
    rank = np.repeat(np.arange(len(start)), end - start)
    span = int(frame.max() - frame.min() + 1)
    key = rank * span + (frame - frame.min())
    gkey = veh * span + (grid - frame.min())
    prev = np.searchsorted(key, gkey, side="right") - 1
    exact = frame[prev] == grid
    nxt = np.minimum(prev + 1, end[veh] - 1)
    gap = np.maximum(frame[nxt] - frame[prev], 1)
    w = np.where(exact, 0.0, (grid - frame[prev]) / gap)
    out = tracks.iloc[prev].reset_index(drop=True)
    if not exact.all():
        for col in tracks.columns:
            if col == "frame" or tracks[col].dtype.kind != "f":
                continue
            a = tracks[col].to_numpy()
            delta = a[nxt] - a[prev]
            if col == "heading":
                delta = wrap_angle(delta)
            vals = a[prev] + w * delta
            out[col] = (wrap_angle(vals) if col == "heading" else vals).astype(a.dtype)
        out["frame"] = grid.astype(tracks["frame"].dtype)
    out["interpolated"] = ~exact
    fps = tracks.attrs.get("fps")
    if fps:
        out["t"] = out["frame"].to_numpy() / float(fps)
    out.attrs = dict(tracks.attrs)
    return out


def _on_grid(tracks: pd.DataFrame, step_frames: int) -> bool:
    frame = tracks["frame"].to_numpy(np.int64)
    if (frame % step_frames).any():
        return False
    start, end = _vehicle_bounds(tracks["track_id"].to_numpy())
    return bool(((frame[end - 1] - frame[start]) // step_frames + 1 == end - start).all())


def build_plan(
    tracks: pd.DataFrame,
    matches: dict[int, VehicleMatch],
    index: LaneIndex,
    georef: Georeference,
    *,
    fps: float,
    step_frames: int = 3,
    model_ids: set[int] | None = None,
    all_model: bool = False,
) -> ReplayPlan:
    """Plan the replay of one segment's ``tracks`` with their ``matches``.

    ``tracks`` must already be on the step grid (:func:`resample_tracks`; matching runs on the
    same rows). ``model_ids`` (track ids) or ``all_model`` select vehicles driven by SUMO's
    models; all other matched vehicles are replayed exactly. Unmatched vehicles are left out
    (the matcher reports them).
    """
    dt = step_length_s(step_frames, fps)
    if not _on_grid(tracks, step_frames):
        raise ValueError(f"tracks are not on the {step_frames}-frame grid: resample_tracks first")
    model_ids = model_ids or set()
    tid = tracks["track_id"].to_numpy()
    start, end = _vehicle_bounds(tid)
    heading = tracks["heading"].to_numpy()
    length = tracks["length"].to_numpy(np.float64)
    fx, fy = tr.front_from_centre(tracks["x"].to_numpy(), tracks["y"].to_numpy(), heading, length)
    sx, sy = georef.site_to_sumo(fx, fy)
    lane = np.full(len(tid), -1, np.int64)
    lpos = np.zeros(len(tid))
    keep = np.zeros(len(tid), bool)
    vehicle = np.full(len(tid), -1, np.int64)
    steps = tracks["frame"].to_numpy(np.int64) // step_frames
    speed = tracks["speed"].to_numpy(np.float64)
    car = tracks["car_id"].to_numpy()
    seg = tracks["segment"].to_numpy()
    width = tracks["width"].to_numpy(np.float64)
    vclass = _vehicle_classes(tracks)
    interp = tracks["interpolated"].to_numpy() if "interpolated" in tracks else np.zeros(len(tid), bool)
    vehicles: list[PlannedVehicle] = []
    for s, e in zip(start.tolist(), end.tolist()):
        track_id = int(tid[s])
        m = matches.get(track_id)
        if m is None or not m.ok:
            continue
        lane[s:e], lpos[s:e], keep[s:e], vehicle[s:e] = m.lane, m.lane_pos, True, len(vehicles)
        mode = MODEL if (all_model or track_id in model_ids) else EXACT
        pv = PlannedVehicle(
            vid=str(track_id), track_id=track_id, car_id=int(car[s]), segment=int(seg[s]),
            route=list(m.route), length=float(np.median(length[s:e])),
            width=float(np.median(width[s:e])), mode=mode,
            first_step=int(steps[s]), last_step=int(steps[e - 1]),
            vclass=str(vclass[s]),
            interpolated_samples=int(interp[s:e].sum()),
        )
        pv.observed_distance_m = _path_length(sx[s:e], sy[s:e])
        if mode == MODEL:
            _set_entry(pv, index, lane[s:e], lpos[s:e], speed[s:e], steps[s:e], sx[s:e], sy[s:e], dt)
        vehicles.append(pv)
    if not vehicles:
        raise UserInputError("no observed vehicle could be matched to the network; nothing to replay")
    is_model = np.array([v.mode == MODEL for v in vehicles])
    mode_col = np.where(is_model[vehicle[keep]], MODEL, EXACT)
    obs = pd.DataFrame({
        "step": steps[keep], "vehicle": vehicle[keep], "track_id": tid[keep],
        "x": tracks["x"].to_numpy()[keep], "y": tracks["y"].to_numpy()[keep],
        "heading": heading[keep], "speed": speed[keep], "length": length[keep],
        "front_x": sx[keep], "front_y": sy[keep], "match_lane": lane[keep],
        "lane_pos": lpos[keep], "mode": mode_col,
    })
    order = np.lexsort((obs["vehicle"].to_numpy(), obs["step"].to_numpy()))
    obs = obs.iloc[order].reset_index(drop=True)
    begin, last = int(obs["step"].iloc[0]), int(obs["step"].iloc[-1])
    ex = obs[obs["mode"] == EXACT]
    return ReplayPlan(
        step_length=dt,
        step_frames=step_frames,
        fps=fps,
        begin_step=begin,
        n_steps=last - begin + 1,
        vehicles=vehicles,
        row_step=ex["step"].to_numpy(np.int64),
        row_vehicle=ex["vehicle"].to_numpy(np.int64),
        row_x=ex["front_x"].to_numpy(),
        row_y=ex["front_y"].to_numpy(),
        row_angle=georef.site_heading_to_bearing(ex["heading"].to_numpy()),
        row_lane=ex["match_lane"].to_numpy(np.int64),
        obs=obs,
        lane_ids=index.lane_ids,
    )


def _vehicle_classes(tracks: pd.DataFrame) -> np.ndarray:
    """Vehicle class per row: the table's ``vclass`` column, else the calibration part's
    length classes (:func:`citysim_twin.tracks.class_from_length`)."""
    if "vclass" in tracks:
        return tracks["vclass"].astype(str).to_numpy()
    return tr.class_from_length(tracks["length"].to_numpy(np.float64))


def _path_length(x: np.ndarray, y: np.ndarray) -> float:
    """Length [m] of the polyline through the points."""
    return float(np.hypot(np.diff(x), np.diff(y)).sum()) if len(x) > 1 else 0.0


def _set_entry(pv: PlannedVehicle, index: LaneIndex, lanes, lane_pos, speed, steps, sx, sy,
               dt: float) -> None:
    """Entry state of a model-driven vehicle: first sample on a normal edge of its route."""
    normal = np.flatnonzero(~index.internal[lanes])
    j = int(normal[0]) if len(normal) else 0
    k = int(lanes[j])
    edge = index.edge_ids[k]
    if edge in pv.route:
        pv.route = pv.route[pv.route.index(edge):]
    pv.depart_lane = int(index.lane_number[k])
    # SUMO places the front bumper at departPos; keep it on the lane
    pv.depart_pos = float(np.clip(lane_pos[j], 0.0, max(index.length[k] - 0.1, 0.0)))
    pv.depart_speed = float(max(speed[j], 0.0))
    pv.depart_time = float(steps[j] * dt)
    pv.first_step = int(steps[j])
    pv.observed_distance_m = _path_length(sx[j:], sy[j:])
    pv.observed_duration_s = float((steps[-1] - steps[j]) * dt)
