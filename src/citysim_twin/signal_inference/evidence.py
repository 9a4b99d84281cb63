"""What each observed vehicle says about the signal: its movement, when it crossed its stop line,
and when it stood first in the queue and drove off.

Per track (canonical tracks, site metres, one segment):

* **movement** ``<approach><turn>`` (``SBL``, ``NBT``, ``EBR`` …): the approach is the compass
  direction of travel on entry, the turn the signed change between the entry and the exit
  direction (each the displacement over the first / last :data:`PATH_M` metres of the path):
  beyond ±:data:`TURN_DEG` a left or right, a U-turn counts as a left. A track that never
  crosses its stop line (still queued when the recording ends) takes its lane's majority
  movement (when ≥ 80 % of the lane's crossing vehicles share it);
* **crossing**: the last time [s] the vehicle's front (centre + length/2 along the lane's
  travel direction) passes the stop line of the last incoming lane it was in, interpolated
  between frames, and the median speed [m/s] around it;
* **head stops**: intervals [s] during which it stood (speed < :data:`STOP_SPEED`) with its
  front within :data:`HEAD_ZONE_M` of the stop line — the first vehicle of a queue, a red;
  the **discharge** is the first time after the last head stop that its speed exceeds
  :data:`MOVE_SPEED`, on the way to its crossing.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.network.reconstruction import compass
from citysim_twin.signal_inference.geometry import StopLine

PATH_M = 8.0
"""Path length [m] over which the entry and exit directions are measured."""
TURN_DEG = 40.0
"""Direction change [deg] beyond which a vehicle turned."""
STOP_SPEED = 0.5
"""Speed [m/s] below which a vehicle stands."""
MOVE_SPEED = 1.0
"""Speed [m/s] above which a standing vehicle has driven off."""
HEAD_ZONE_M = 4.0
"""Largest distance [m] of a standing vehicle's front before its stop line to count as the head
of the queue (the next vehicle stands one length plus a gap, ≳ 6 m, further back)."""
SPEED_WINDOW = 9
"""Frames of the running median that smooths the speed column (noise, dropped frames)."""


@dataclass
class VehicleEvidence:
    """What one track tells: see the module docstring. Times [s] on the segment clock."""

    track_id: int
    movement: str
    movement_from: str  # "path" | "lane"
    lane: int | None
    crossing_t: float | None = None
    crossing_speed: float | None = None
    head_stops: list[tuple[float, float]] = field(default_factory=list)
    discharge_t: float | None = None


def _bearing(georef: Georeference, dx: float, dy: float) -> float:
    return float(georef.site_heading_to_bearing(np.arctan2(dy, dx)))


def _end_direction(x: np.ndarray, y: np.ndarray, at_start: bool) -> tuple[float, float] | None:
    """Displacement over the first (or last) :data:`PATH_M` metres; None when shorter."""
    if not at_start:
        x, y = x[::-1], y[::-1]
    dist = np.hypot(x - x[0], y - y[0])
    far = np.flatnonzero(dist >= PATH_M)
    if not len(far):
        return None
    i = far[0]
    dx, dy = x[i] - x[0], y[i] - y[0]
    return (dx, dy) if at_start else (-dx, -dy)


def path_movement(x: np.ndarray, y: np.ndarray, georef: Georeference) -> str | None:
    """Movement of a path from its entry and exit directions; None for a path shorter than two
    :data:`PATH_M` or one that does not turn or go straight through (it never left its lane)."""
    entry = _end_direction(x, y, True)
    leave = _end_direction(x, y, False)
    if entry is None or leave is None or np.hypot(x[-1] - x[0], y[-1] - y[0]) < 2 * PATH_M:
        return None
    b0, b1 = _bearing(georef, *entry), _bearing(georef, *leave)
    turn = (b1 - b0 + 180.0) % 360.0 - 180.0
    kind = "L" if turn < -TURN_DEG or abs(turn) > 135.0 else "R" if turn > TURN_DEG else "T"
    return compass(b0) + kind


def _running_median(v: np.ndarray, width: int) -> np.ndarray:
    if len(v) < width:
        return np.full(len(v), float(np.median(v))) if len(v) else v
    pad = width // 2
    padded = np.pad(v, pad, mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, width)
    return np.median(windows, axis=1)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) row index of each run of True in ``mask``."""
    edges = np.diff(np.r_[0, mask.astype(np.int8), 0])
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1, strict=True))


def track_evidence(track: pd.DataFrame, stop_lines: dict[int, StopLine],
                   georef: Georeference) -> VehicleEvidence | None:
    """Evidence of one track (rows of one vehicle, sorted by frame); None when it never drove on
    an incoming lane."""
    lanes = track["lane_id"].to_numpy()
    on_incoming = np.isin(lanes, list(stop_lines))
    if not on_incoming.any():
        return None
    t = track["t"].to_numpy()
    x, y = track["x"].to_numpy(), track["y"].to_numpy()
    speed = _running_median(track["speed"].to_numpy(np.float64), SPEED_WINDOW)
    last = int(np.flatnonzero(on_incoming)[-1])
    line = stop_lines[int(lanes[last])]
    half = float(track["length"].iloc[0]) / 2.0
    front = line.along(x, y) + half
    ev = VehicleEvidence(int(track["track_id"].iloc[0]), "", "lane", line.lane)

    past = front >= 0.0
    ups = np.flatnonzero(~past[:-1] & past[1:])
    if len(ups) and past[-1]:
        i = int(ups[-1])
        w = (0.0 - front[i]) / (front[i + 1] - front[i])
        ev.crossing_t = float(t[i] + w * (t[i + 1] - t[i]))
        lo, hi = max(0, i - 5), min(len(t), i + 6)
        ev.crossing_speed = float(np.median(speed[lo:hi]))
        movement = path_movement(x, y, georef)  # the path says nothing before the stop line
        if movement is not None:
            ev.movement, ev.movement_from = movement, "path"
    before = np.arange(len(t)) <= (int(ups[-1]) if len(ups) else len(t) - 1)
    head = (speed < STOP_SPEED) & (front > -HEAD_ZONE_M) & (front < 0.5) & before
    runs = _runs(head)
    ev.head_stops = [(float(t[a]), float(t[b])) for a, b in runs if t[b] - t[a] >= 0.3]
    if ev.head_stops and ev.crossing_t is not None:
        last_stop_end = max(b for a, b in runs if t[b] - t[a] >= 0.3)
        after = np.flatnonzero((np.arange(len(t)) > last_stop_end) & (speed > MOVE_SPEED))
        if len(after) and t[after[0]] <= ev.crossing_t:
            j = int(after[0])
            ev.discharge_t = float(t[j])
    return ev


def segment_evidence(tracks: pd.DataFrame, stop_lines: dict[int, StopLine],
                     georef: Georeference) -> list[VehicleEvidence]:
    """Evidence of every vehicle of one segment; lane-majority movements filled in."""
    out = [ev for _, track in tracks.groupby("track_id", sort=True)
           if (ev := track_evidence(track, stop_lines, georef)) is not None]
    by_lane: dict[int, dict[str, int]] = {}
    for ev in out:
        if ev.movement_from == "path" and ev.lane is not None:
            counts = by_lane.setdefault(ev.lane, {})
            counts[ev.movement] = counts.get(ev.movement, 0) + 1
    for ev in out:
        if ev.movement_from == "lane":
            lane_counts = by_lane.get(ev.lane, {}) if ev.lane is not None else {}
            if lane_counts:
                best, n = max(lane_counts.items(), key=lambda kv: (kv[1], kv[0]))
                ev.movement = best if n >= 0.8 * sum(lane_counts.values()) else ""
            else:
                ev.movement = ""
    return [ev for ev in out if ev.movement]
