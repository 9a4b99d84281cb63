"""Frame-by-frame TTC scan of a track table: every close pair, every sampled frame.

Frames are sampled every ``step_s`` seconds (default 0.1 s = SUMO's default step, so observed
30 fps data and simulated 10 Hz data are scored at the same rate). At each sampled frame the
vehicles' swept bounds over the TTC horizon are pruned with sweep-and-prune
(:func:`citysim_twin.safety.pruning.overlapping_pairs`) — two boxes whose swept bounds do not
overlap cannot touch within the horizon — and the remaining pairs get the exact box TTC, the
centre-point TTC and DRAC (:mod:`citysim_twin.safety.measures`).

The result is a *pair-frame* table: one row per (frame, pair) where a box or centre TTC is within
the horizon or the boxes overlap. Events are built from it in :mod:`citysim_twin.safety.events`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pandas as pd

from citysim_twin.safety.measures import Boxes, box_ttc, centre_ttc, drac
from citysim_twin.safety.pruning import box_half_extents, overlapping_pairs, swept_aabb
from citysim_twin.tracks import same_vehicle

log = logging.getLogger(__name__)

PAIR_FRAME_COLUMNS = (
    "frame", "t", "track_a", "track_b", "ttc_box", "ttc_centre", "overlap", "drac",
    "x_a", "y_a", "x_b", "y_b", "heading_a", "heading_b", "speed_a", "speed_b",
    "lane_a", "lane_b", "lon_b_from_a", "following", "x_hit", "y_hit",
)
FOLLOW_MAX_ANGLE_DEG = 75.0


def infer_fps(tracks: pd.DataFrame) -> float:
    """Frame rate [Hz]: ``attrs['fps']`` when present, else from frame and time steps."""
    fps = tracks.attrs.get("fps")
    if fps:
        return float(fps)
    df = tracks[["track_id", "frame", "t"]]
    same = df["track_id"].to_numpy()[1:] == df["track_id"].to_numpy()[:-1]
    dframe = np.diff(df["frame"].to_numpy())[same]
    dt = np.diff(df["t"].to_numpy())[same]
    ok = dt > 0
    if not ok.any():
        return 30.0
    return float(np.median(dframe[ok] / dt[ok]))


def frame_stride(fps: float, step_s: float) -> int:
    """Frames between samples so that samples are ``step_s`` apart (at least 1)."""
    return max(1, int(round(step_s * fps)))


def sampled_rows(tracks: pd.DataFrame, stride: int) -> pd.DataFrame:
    """Rows whose frame is on the sampling grid (frame ≡ first frame mod ``stride``)."""
    if stride <= 1 or tracks.empty:
        return tracks
    f = tracks["frame"].to_numpy()
    return tracks[(f - f.min()) % stride == 0]


def following_mask(a: Boxes, b: Boxes, lane_a: np.ndarray, lane_b: np.ndarray) -> np.ndarray:
    """Pairs in a following relation: heading difference ≤ 75°, one ahead of the other, and the
    leader in the follower's lane (same laneId ≥ 0) or inside its swept path (lateral offset of
    the centres ≤ half the summed widths)."""
    cos_diff = a.cos * b.cos + a.sin * b.sin
    dx, dy = b.x - a.x, b.y - a.y
    lon_a = dx * a.cos + dy * a.sin  # > 0: b ahead of a
    a_follows = lon_a > 0
    # lateral offset measured in the follower's frame
    lat = np.where(a_follows, dx * a.sin - dy * a.cos, dx * b.sin - dy * b.cos)
    same_lane = (lane_a == lane_b) & (lane_a >= 0)
    in_path = np.abs(lat) <= a.half_width + b.half_width
    aligned = cos_diff >= np.cos(np.radians(FOLLOW_MAX_ANGLE_DEG))
    return aligned & (lon_a != 0) & (same_lane | in_path)


def boxes_of(rows: pd.DataFrame) -> Boxes:
    """:class:`Boxes` for the rows of a canonical table (velocity = speed along the heading)."""
    return Boxes.from_pose(
        rows["x"].to_numpy(), rows["y"].to_numpy(), rows["heading"].to_numpy(),
        rows["speed"].to_numpy(), rows["length"].to_numpy(np.float64),
        rows["width"].to_numpy(np.float64),
    )


@dataclass(frozen=True)
class ScanResult:
    """The pair-frame table and how much work the scan did."""

    pair_frames: pd.DataFrame
    frames: int
    candidate_pairs: int
    all_pairs: int


def scan_ttc(
    tracks: pd.DataFrame, *, horizon_s: float = 5.0, step_s: float = 0.1, chunk_frames: int = 300,
    advance=None,
) -> ScanResult:
    """Scan one segment's tracks; see the module docstring. ``advance(n)`` reports frames done."""
    fps = infer_fps(tracks)
    rows = sampled_rows(tracks, frame_stride(fps, step_s))
    frames = np.unique(rows["frame"].to_numpy())
    parts: list[dict[str, np.ndarray]] = []
    n_cand = n_all = 0
    frame_col = rows["frame"].to_numpy()
    order = np.argsort(frame_col, kind="stable")
    rows = rows.iloc[order]
    frame_col = frame_col[order]
    for start in range(0, len(frames), chunk_frames):
        f0, f1 = frames[start], frames[min(start + chunk_frames, len(frames)) - 1]
        lo, hi = np.searchsorted(frame_col, [f0, f1 + 1])
        part, cand, allp = _scan_chunk(rows.iloc[lo:hi], horizon_s)
        n_cand += cand
        n_all += allp
        if part is not None:
            parts.append(part)
        if advance is not None:
            advance(min(chunk_frames, len(frames) - start))
    if parts:
        table = pd.DataFrame({c: np.concatenate([p[c] for p in parts]) for c in PAIR_FRAME_COLUMNS})
    else:
        table = pd.DataFrame({c: np.zeros(0) for c in PAIR_FRAME_COLUMNS})
    log.debug("TTC scan: %d frames, %d candidate pairs of %d", len(frames), n_cand, n_all)
    return ScanResult(table, int(len(frames)), n_cand, n_all)


def _scan_chunk(rows: pd.DataFrame, horizon: float):
    frame = rows["frame"].to_numpy(np.int64)
    counts = np.unique(frame, return_counts=True)[1]
    all_pairs = int((counts * (counts - 1) // 2).sum())
    boxes = boxes_of(rows)
    ex, ey = box_half_extents(boxes.cos, boxes.sin, boxes.half_length, boxes.half_width)
    bounds = swept_aabb(boxes.x, boxes.y, ex, ey, boxes.vx * horizon, boxes.vy * horizon)
    i, j = overlapping_pairs(frame, *bounds)
    track = rows["track_id"].to_numpy()
    other = ~same_vehicle(track[i], track[j])  # never two pieces of one vehicle
    i, j = i[other], j[other]
    if len(i) == 0:
        return None, 0, all_pairs
    swap = track[i] > track[j]  # order every pair as (smaller id, larger id)
    i, j = np.where(swap, j, i), np.where(swap, i, j)
    a, b = boxes.take(i), boxes.take(j)
    ttc_b, overlap = box_ttc(a, b, horizon)
    lane = rows["lane_id"].to_numpy()
    follow = following_mask(a, b, lane[i], lane[j])
    ttc_c = np.where(follow, centre_ttc(a, b, horizon), np.inf)
    keep = np.isfinite(ttc_b) | overlap | np.isfinite(ttc_c)
    if not keep.any():
        return None, len(i), all_pairs
    i, j, ttc_b, overlap, ttc_c = i[keep], j[keep], ttc_b[keep], overlap[keep], ttc_c[keep]
    follow = follow[keep]
    a, b = boxes.take(i), boxes.take(j)
    # predicted contact point: midpoint of the centres at t + TTC (now when overlapping)
    th = np.where(np.isfinite(ttc_b), ttc_b, 0.0)
    x_hit = 0.5 * (a.x + a.vx * th + b.x + b.vx * th)
    y_hit = 0.5 * (a.y + a.vy * th + b.y + b.vy * th)
    speed = rows["speed"].to_numpy()
    part = {
        "frame": frame[i], "t": rows["t"].to_numpy()[i],
        "track_a": track[i], "track_b": track[j],
        "ttc_box": ttc_b, "ttc_centre": ttc_c, "overlap": overlap, "drac": drac(a, b, ttc_b),
        "x_a": a.x, "y_a": a.y, "x_b": b.x, "y_b": b.y,
        "heading_a": a.heading, "heading_b": b.heading,
        "speed_a": speed[i], "speed_b": speed[j], "lane_a": lane[i], "lane_b": lane[j],
        "lon_b_from_a": (b.x - a.x) * a.cos + (b.y - a.y) * a.sin,
        "following": follow, "x_hit": x_hit, "y_hit": y_hit,
    }
    return part, len(keep), all_pairs
