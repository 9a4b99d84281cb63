"""Leader–follower pairs from canonical tracks: detection, validation, smoothing, 1-D reduction.

A pair episode is a stretch of frames during which a follower has the same vehicle directly ahead
in the same lane polygon (``lane_id``), neither changes lane, the gap stays valid and the stretch
lasts at least ``min_duration_s``. Episodes end where the leader changes (cut-in, cut-out), either
vehicle changes lane or leaves the lane polygons, or frames are missing for longer than
``max_frame_gap``; short holes (dropped frames/rows) are filled by linear interpolation.

Geometry (site frame, :mod:`citysim_twin.tracks`): the ordering in a lane is by projection on the
lane's mean heading; the gap is ``leader rear − follower front`` measured along the follower's
heading: ``(p_leader − p_follower)·u_follower − (L_leader + L_follower)/2``.

Smoothing (documented in the README): measured box centres jitter (synthetic default σ = 0.1 m
per axis), and differencing them for speeds amplifies that tenfold at 30 fps. Before fitting,
positions and headings are smoothed with a Savitzky–Golay filter (window ``smooth_s``, quadratic),
the follower's path is reduced to an arc length ``s`` (sum of the steps projected on its heading;
not clipped at zero, which would turn standstill jitter into creep), the leader is placed at
``s + L_f/2 + gap + L_l`` (front bumper) and made monotone by isotonic regression (a replayed
vehicle cannot reverse), and everything is resampled to
the simulation step (every ``step_frames``-th frame; 0.1 s = 3 frames: SUMO time is in whole
milliseconds, so 1/30 s is not a valid SUMO step).
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.tracks import class_from_length, same_vehicle, vehicle_of

log = logging.getLogger(__name__)



@dataclass(frozen=True)
class PairOptions:
    """Settings of pair extraction (units in the names)."""

    min_duration_s: float = 15.0
    max_gap_m: float = 80.0
    max_lateral_m: float = 1.5
    max_frame_gap: int = 6
    min_follower_speed_mps: float = 1.0
    smooth_s: float = 1.0
    step_frames: int = 3

    def validate(self) -> PairOptions:
        problems = []
        if not self.min_duration_s > 0:
            problems.append(f"--min-duration must be positive, got {self.min_duration_s}")
        if self.step_frames < 1:
            problems.append(f"step_frames must be >= 1, got {self.step_frames}")
        if not self.max_gap_m > 0:
            problems.append(f"max_gap_m must be positive, got {self.max_gap_m}")
        if problems:
            raise UserInputError("; ".join(problems))
        return self


@dataclass
class Pair:
    """One leader–follower episode reduced to one axis, sampled at the simulation step ``dt``.

    Positions are front bumpers [m] on the follower's arc-length axis; speeds [m/s].
    """

    pair_id: str
    segment: int
    leader_id: int
    follower_id: int
    follower_car_id: int
    follower_class: str
    lane_id: int
    frame0: int
    dt: float
    leader_front: np.ndarray
    leader_speed: np.ndarray
    leader_length: float
    follower_front: np.ndarray
    follower_speed: np.ndarray
    follower_length: float
    extra: dict = field(default_factory=dict)

    @property
    def n_steps(self) -> int:
        return len(self.leader_front)

    @property
    def duration_s(self) -> float:
        return (self.n_steps - 1) * self.dt

    @property
    def initial_speed(self) -> float:
        """The follower's speed at step 0 [m/s] (observed; a measured −0.0x is 0)."""
        return max(0.0, float(self.follower_speed[0]))

    @property
    def leader_rear(self) -> np.ndarray:
        return self.leader_front - self.leader_length

    @property
    def gap(self) -> np.ndarray:
        """Observed gap [m] (leader rear − follower front)."""
        return self.leader_rear - self.follower_front


@dataclass
class PairReport:
    """Counts of pair extraction and why candidate episodes were dropped."""

    candidates: int = 0
    pairs: int = 0
    dropped: Counter = field(default_factory=Counter)
    rows_without_lane: int = 0
    rows: int = 0
    vehicles: int = 0
    class_source: str = ""
    longest_candidate_s: float = 0.0

    def describe(self) -> dict:
        return {
            "candidates": self.candidates,
            "longest_candidate_s": self.longest_candidate_s,
            "rows": self.rows,
            "pairs": self.pairs,
            "dropped": dict(sorted(self.dropped.items())),
            "rows_without_lane": self.rows_without_lane,
            "vehicles": self.vehicles,
            "class_source": self.class_source,
        }


def _lane_directions(lane: np.ndarray, heading: np.ndarray) -> dict[int, tuple[float, float]]:
    """Unit vector of each lane's circular-mean heading."""
    out = {}
    frame = pd.DataFrame({"lane": lane, "c": np.cos(heading), "s": np.sin(heading)})
    for lane_id, g in frame.groupby("lane", sort=True):
        c, s = g["c"].mean(), g["s"].mean()
        n = np.hypot(c, s) or 1.0
        out[int(lane_id)] = (c / n, s / n)
    return out


def find_links(seg: pd.DataFrame) -> pd.DataFrame:
    """Per frame and lane, each vehicle's immediate leader (rows of one segment, lane ≥ 0).

    Returns columns ``frame, lane_id, follower, leader`` (track ids; never two pieces of one
    vehicle, :func:`~citysim_twin.tracks.same_vehicle`).
    """
    lane = seg["lane_id"].to_numpy()
    dirs = _lane_directions(lane, seg["heading"].to_numpy())
    ux = np.array([dirs[int(k)][0] for k in lane])
    uy = np.array([dirs[int(k)][1] for k in lane])
    proj = seg["x"].to_numpy() * ux + seg["y"].to_numpy() * uy
    frame = seg["frame"].to_numpy()
    order = np.lexsort((proj, lane, frame))
    f, ln, tid = frame[order], lane[order], seg["track_id"].to_numpy()[order]
    same = (f[1:] == f[:-1]) & (ln[1:] == ln[:-1]) & ~same_vehicle(tid[1:], tid[:-1])
    return pd.DataFrame(
        {"frame": f[:-1][same], "lane_id": ln[:-1][same], "follower": tid[:-1][same],
         "leader": tid[1:][same]}
    )


def _run_bounds(links: pd.DataFrame, max_frame_gap: int) -> tuple[np.ndarray, np.ndarray]:
    """Start/end row indices of contiguous (follower, leader, lane) runs of sorted ``links``."""
    fol, lead = links["follower"].to_numpy(), links["leader"].to_numpy()
    lane, frame = links["lane_id"].to_numpy(), links["frame"].to_numpy()
    brk = np.ones(len(fol), bool)
    brk[1:] = (
        (fol[1:] != fol[:-1]) | (lead[1:] != lead[:-1]) | (lane[1:] != lane[:-1])
        | (frame[1:] - frame[:-1] > max_frame_gap)
    )
    starts = np.flatnonzero(brk)
    return starts, np.r_[starts[1:] - 1, len(fol) - 1]


def _runs(links: pd.DataFrame, max_frame_gap: int) -> list[tuple[int, int, int, int, int]]:
    """Contiguous (follower, leader, lane) runs: (follower, leader, lane, first, last frame).

    Flickers shorter than ``max_frame_gap`` frames (a leader missed in one frame, a box centre
    jittering over a lane border) are removed first, so the run around them stays one run.
    """
    links = links.sort_values(["follower", "frame"], kind="stable").reset_index(drop=True)
    if links.empty:
        return []
    starts, ends = _run_bounds(links, max_frame_gap)
    short = (links["frame"].to_numpy()[ends] - links["frame"].to_numpy()[starts]) < max_frame_gap
    keep = np.ones(len(links), bool)
    for a, b in zip(starts[short], ends[short]):
        keep[a : b + 1] = False
    links = links[keep].reset_index(drop=True)
    if links.empty:
        return []
    starts, ends = _run_bounds(links, max_frame_gap)
    fol, lead = links["follower"].to_numpy(), links["leader"].to_numpy()
    lane, frame = links["lane_id"].to_numpy(), links["frame"].to_numpy()
    return [
        (int(fol[a]), int(lead[a]), int(lane[a]), int(frame[a]), int(frame[b]))
        for a, b in zip(starts, ends)
    ]


def _resample(track: pd.DataFrame, frames: np.ndarray) -> dict[str, np.ndarray]:
    """x, y, unwrapped heading of one track interpolated at ``frames`` (fills short holes)."""
    f = track["frame"].to_numpy()
    h = np.unwrap(track["heading"].to_numpy())
    return {
        "x": np.interp(frames, f, track["x"].to_numpy()),
        "y": np.interp(frames, f, track["y"].to_numpy()),
        "heading": np.interp(frames, f, h),
    }


def _smooth(a: np.ndarray, window: int) -> np.ndarray:
    if window < 5 or len(a) <= window:
        return a
    from scipy.signal import savgol_filter  # noqa: PLC0415 (scipy.signal: ~1 s of CLI start-up)

    return savgol_filter(a, window, 2, mode="interp")


def _valid_stretches(ok: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index ranges where ``ok`` is True."""
    padded = np.r_[False, ok, False].astype(np.int8)
    d = np.diff(padded)
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)))


def extract_pairs(
    tracks: pd.DataFrame,
    options: PairOptions = PairOptions(),
    *,
    vehicle_class: dict[int, str] | None = None,
    fps: float | None = None,
) -> tuple[list[Pair], PairReport]:
    """All valid leader–follower episodes in canonical ``tracks`` and the extraction report.

    ``vehicle_class`` maps ``track_id`` → class name (e.g. from a synthetic ground truth; or the
    vehicle, :func:`~citysim_twin.tracks.vehicle_of`, for all its pieces); without
    it a ``vehicle_class`` column is used when present, else :func:`class_from_length`.
    """
    options.validate()
    fps = float(fps or tracks.attrs.get("fps", 30.0))
    report = PairReport()
    report.rows_without_lane = int((tracks["lane_id"] < 0).sum())
    report.rows = len(tracks)
    report.vehicles = int(tracks["track_id"].nunique())
    lengths = tracks.groupby("track_id")["length"].median()
    if vehicle_class is not None:
        given = {int(k): str(v) for k, v in vehicle_class.items()}
        ids = np.unique(tracks["track_id"].to_numpy())
        classes = {int(t): given.get(int(t), given.get(int(v))) for t, v in
                   zip(ids, vehicle_of(ids), strict=True) if int(t) in given or int(v) in given}
        report.class_source = "given (ground truth)"
    elif "vehicle_class" in tracks.columns:
        classes = tracks.groupby("track_id")["vehicle_class"].first().astype(str).to_dict()
        report.class_source = "vehicle_class column"
    else:
        classes = dict(zip(lengths.index, class_from_length(lengths.to_numpy())))
        report.class_source = "approximated from box length"
    window = int(round(options.smooth_s * fps)) | 1
    min_frames = int(np.ceil(options.min_duration_s * fps))
    pairs: list[Pair] = []
    on_lane = tracks[tracks["lane_id"] >= 0]
    for seg_id, seg in on_lane.groupby("segment", sort=True):
        by_track = {int(k): g for k, g in tracks[tracks["segment"] == seg_id].groupby("track_id")}
        for fol, lead, lane, f0, f1 in _runs(find_links(seg), options.max_frame_gap):
            report.candidates += 1
            report.longest_candidate_s = max(report.longest_candidate_s, (f1 - f0) / fps)
            if f1 - f0 < min_frames:
                report.dropped["shorter_than_min_duration"] += 1
                continue
            frames = np.arange(f0, f1 + 1)
            made, reason = _episodes(
                by_track[fol], by_track[lead], frames, options, window, min_frames, fps
            )
            if not made:
                report.dropped[reason] += 1
                continue
            for (a, _b), arrays in made:
                pairs.append(
                    Pair(
                        pair_id=f"{seg_id}:{lead}>{fol}@{frames[a]}",
                        segment=int(seg_id), leader_id=lead, follower_id=fol,
                        follower_car_id=int(by_track[fol]["car_id"].iloc[0]),
                        follower_class=str(classes.get(fol, "car")), lane_id=lane,
                        frame0=int(frames[a]), dt=options.step_frames / fps,
                        leader_length=float(lengths[lead]), follower_length=float(lengths[fol]),
                        **arrays,
                    )
                )
    report.pairs = len(pairs)
    log.info("pairs: %d of %d candidate episodes (dropped: %s)", report.pairs,
             report.candidates, dict(report.dropped))
    return pairs, report


def _episodes(fol_track, lead_track, frames, options, window, min_frames, fps):
    """Valid sub-episodes of one run, reduced to 1-D arrays; or ([], drop reason)."""
    fo, le = _resample(fol_track, frames), _resample(lead_track, frames)
    Lf = float(fol_track["length"].median())
    Ll = float(lead_track["length"].median())
    for d in (fo, le):
        for k in d:
            d[k] = _smooth(d[k], window)
    ux, uy = np.cos(fo["heading"]), np.sin(fo["heading"])
    dx, dy = le["x"] - fo["x"], le["y"] - fo["y"]
    along = dx * ux + dy * uy
    lateral = np.abs(-dx * uy + dy * ux)
    gap = along - 0.5 * (Ll + Lf)
    checks = {
        "gap_not_positive": gap > 0.0,
        "gap_above_max": gap <= options.max_gap_m,
        "lateral_offset_above_max": lateral <= options.max_lateral_m,
    }
    ok = np.logical_and.reduce(list(checks.values()))
    stretches = [(a, b) for a, b in _valid_stretches(ok) if b - 1 - a >= min_frames]
    if not stretches:
        failing = [(int((~c).sum()), name) for name, c in checks.items() if (~c).any()]
        return [], (max(failing)[1] if failing else "shorter_than_min_duration")
    # arc length: forward-projected steps, not clipped (clipping would turn jitter into creep)
    step_ds = np.diff(fo["x"]) * ux[1:] + np.diff(fo["y"]) * uy[1:]
    s = np.r_[0.0, np.cumsum(step_ds)]
    from scipy.optimize import isotonic_regression  # noqa: PLC0415 (scipy.optimize: CLI start-up)

    made = []
    reason = "follower_stationary"
    dt_frame = 1.0 / fps
    for a, b in stretches:
        idx = np.arange(a, b, options.step_frames)
        s_f = s[a:b] - s[a] + 0.5 * Lf  # follower front at full rate
        # the replayed leader cannot reverse: least-squares monotone fit of its positions
        lead_front = isotonic_regression(s_f + gap[a:b] + Ll).x
        v_f = np.gradient(s_f, dt_frame)
        v_l = np.gradient(lead_front, dt_frame)
        sel = idx - a
        if v_f[sel].max() < options.min_follower_speed_mps:
            continue
        made.append(((a, b), {
            "leader_front": lead_front[sel], "leader_speed": np.maximum(v_l[sel], 0.0),
            "follower_front": s_f[sel], "follower_speed": v_f[sel],
        }))
    return made, reason
