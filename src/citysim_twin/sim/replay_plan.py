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
import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference, wrap_angle
from citysim_twin.mapmatch import LaneIndex, VehicleMatch, front_bumper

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
    step_start: np.ndarray = field(default=None)  # row offsets per step (n_steps + 1)
    lane_ids: list[str] = field(default_factory=list)

    def __post_init__(self):
        if self.step_start is None:
            rel = self.row_step - self.begin_step
            self.step_start = np.searchsorted(rel, np.arange(self.n_steps + 1))

    @property
    def data_begin_time(self) -> float:
        return self.begin_step * self.step_length


def resample_vehicle(sub: pd.DataFrame, step_frames: int) -> tuple[pd.DataFrame, int]:
    """Rows of one vehicle on the grid ``frame % step_frames == 0``; (rows, interpolated count)."""
    frames = sub["frame"].to_numpy()
    f0 = int(math.ceil(frames[0] / step_frames) * step_frames)
    grid = np.arange(f0, frames[-1] + 1, step_frames)
    if len(grid) == 0:
        return sub.iloc[:0], 0
    pos = np.searchsorted(frames, grid)
    exact = (pos < len(frames)) & (frames[np.minimum(pos, len(frames) - 1)] == grid)
    if exact.all():
        return sub.iloc[pos].reset_index(drop=True), 0
    out = {"frame": grid}
    heading = np.unwrap(sub["heading"].to_numpy())
    for col in ("x", "y", "speed", "lane_pos", "front_x", "front_y"):
        out[col] = np.interp(grid, frames, sub[col].to_numpy())
    out["heading"] = wrap_angle(np.interp(grid, frames, heading))
    near = np.clip(np.searchsorted(frames, grid, side="right") - 1, 0, len(frames) - 1)
    res = sub.iloc[near].reset_index(drop=True).copy()
    for col, val in out.items():
        res[col] = val
    return res, int((~exact).sum())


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
    """Plan the replay of one segment's ``tracks`` (canonical, sorted) with their ``matches``.

    ``model_ids`` (track ids) or ``all_model`` select vehicles driven by SUMO's models; all other
    matched vehicles are replayed exactly. Unmatched vehicles are left out (the matcher reports
    them).
    """
    dt = step_length_s(step_frames, fps)
    model_ids = model_ids or set()
    fx, fy = front_bumper(
        tracks["x"].to_numpy(), tracks["y"].to_numpy(), tracks["heading"].to_numpy(),
        tracks["length"].to_numpy(np.float64),
    )
    sx, sy = georef.site_to_sumo(fx, fy)
    work = tracks.assign(front_x=sx, front_y=sy)
    lane_col = np.full(len(work), -1, np.int64)
    lpos = np.zeros(len(work))
    tid = work["track_id"].to_numpy()
    bounds = np.r_[0, np.flatnonzero(np.diff(tid)) + 1, len(tid)]
    for s, e in zip(bounds[:-1], bounds[1:]):
        m = matches.get(int(tid[s]))
        if m is not None and m.ok:
            lane_col[s:e] = m.lane
            lpos[s:e] = m.lane_pos
    work["match_lane"] = lane_col
    work["lane_pos"] = lpos

    vehicles: list[PlannedVehicle] = []
    pieces = []
    for s, e in zip(bounds[:-1], bounds[1:]):
        track_id = int(tid[s])
        m = matches.get(track_id)
        if m is None or not m.ok:
            continue
        rows, n_interp = resample_vehicle(work.iloc[s:e], step_frames)
        if len(rows) == 0:
            log.info("vehicle %s has no sample on the %d-frame grid; skipped", track_id, step_frames)
            continue
        steps = (rows["frame"].to_numpy() // step_frames).astype(np.int64)
        mode = MODEL if (all_model or track_id in model_ids) else EXACT
        pv = PlannedVehicle(
            vid=str(track_id),
            track_id=track_id,
            car_id=int(rows["car_id"].iloc[0]),
            segment=int(rows["segment"].iloc[0]),
            route=list(m.route),
            length=float(np.median(rows["length"])),
            width=float(np.median(rows["width"])),
            mode=mode,
            first_step=int(steps[0]),
            last_step=int(steps[-1]),
            vclass=str(rows["vclass"].iloc[0]) if "vclass" in rows else "passenger",
            interpolated_samples=n_interp,
        )
        fxy = rows[["front_x", "front_y"]].to_numpy()
        pv.observed_distance_m = float(np.hypot(*np.diff(fxy, axis=0).T).sum()) if len(fxy) > 1 else 0.0
        if mode == MODEL:
            _set_entry(pv, rows, index, steps, dt)
        rows = rows.assign(step=steps, vehicle=len(vehicles), mode=mode)
        pieces.append(rows)
        vehicles.append(pv)
    if not pieces:
        raise UserInputError("no observed vehicle could be matched to the network; nothing to replay")
    obs = pd.concat(pieces, ignore_index=True)
    obs = obs.sort_values(["step", "vehicle"], kind="stable").reset_index(drop=True)
    begin = int(obs["step"].min())
    end = int(obs["step"].max())
    ex = obs[obs["mode"] == EXACT]
    bearing = georef.site_heading_to_bearing(ex["heading"].to_numpy())
    return ReplayPlan(
        step_length=dt,
        step_frames=step_frames,
        fps=fps,
        begin_step=begin,
        n_steps=end - begin + 1,
        vehicles=vehicles,
        row_step=ex["step"].to_numpy(np.int64),
        row_vehicle=ex["vehicle"].to_numpy(np.int64),
        row_x=ex["front_x"].to_numpy(),
        row_y=ex["front_y"].to_numpy(),
        row_angle=bearing,
        row_lane=ex["match_lane"].to_numpy(np.int64),
        obs=obs,
        lane_ids=index.lane_ids,
    )


def _set_entry(pv: PlannedVehicle, rows: pd.DataFrame, index: LaneIndex, steps, dt: float) -> None:
    """Entry state of a model-driven vehicle: first sample on a normal edge of its route."""
    lanes = rows["match_lane"].to_numpy()
    normal = np.flatnonzero(~index.internal[lanes])
    j = int(normal[0]) if len(normal) else 0
    k = int(lanes[j])
    edge = index.edge_ids[k]
    if edge in pv.route:
        pv.route = pv.route[pv.route.index(edge):]
    pv.depart_lane = int(index.lane_number[k])
    # SUMO places the front bumper at departPos; keep it on the lane
    pv.depart_pos = float(np.clip(rows["lane_pos"].iloc[j], 0.0, max(index.length[k] - 0.1, 0.0)))
    pv.depart_speed = float(max(rows["speed"].iloc[j], 0.0))
    pv.depart_time = float(steps[j] * dt)
    pv.first_step = int(steps[j])
    fxy = rows[["front_x", "front_y"]].to_numpy()[j:]
    pv.observed_distance_m = float(np.hypot(*np.diff(fxy, axis=0).T).sum()) if len(fxy) > 1 else 0.0
    pv.observed_duration_s = float((steps[-1] - steps[j]) * dt)
