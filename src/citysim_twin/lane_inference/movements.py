"""Movements: entry lane → exit lane of every vehicle, counted, with a representative path.

Each moving sample takes the inferred lane whose polygon contains it (the CitySim laneId rule,
:func:`citysim_twin.io.lanes.lane_id_at`, on the inferred polygons). A vehicle's lane runs
shorter than ``min_dwell_s`` are flicker and ignored; its first stable run is its **entry
lane**, its last its **exit lane**. The turn is named from the median change of the vehicles'
own travel direction from entering the entry lane to leaving the exit lane (left =
counter-clockwise): ``through`` below 45°, ``u_turn`` above 150°, else ``left`` / ``right``.
The representative path of a movement is the path, from the end of its entry run to the start
of its exit run (with up to 10 m on either side), of the vehicle whose path length is the
movement's median. Counts per 15 min go by the time the vehicle leaves its entry lane, per segment.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from citysim_twin.lane_inference.geometry import arc_length, resample, wrap
from citysim_twin.lane_inference.infer import InferredLane, Samples

INTERVAL_S = 900.0
"""Turning-movement count interval [s] (15 min)."""


@dataclass
class Movement:
    """One entry lane → exit lane pair: vehicles, turn, representative path [m, site frame] and
    counts per interval: ``counts`` maps (segment, interval start [s]) → vehicles."""

    entry_lane: int
    exit_lane: int
    turn: str
    vehicles: int
    path_m: np.ndarray
    counts: dict[tuple[int, float], int] = field(default_factory=dict)
    track_ids: list[int] = field(default_factory=list, repr=False)

    def describe(self) -> dict:
        return {
            "entry_lane": self.entry_lane, "exit_lane": self.exit_lane, "turn": self.turn,
            "vehicles": self.vehicles,
            "path_m": [[round(float(x), 2), round(float(y), 2)] for x, y in self.path_m],
            "counts_15min": [{"segment": s, "start_s": a, "end_s": a + INTERVAL_S, "vehicles": n}
                             for (s, a), n in sorted(self.counts.items())],
        }


def turn_name(delta_rad: float, through_deg: float = 45.0) -> str:
    """``through`` / ``left`` / ``right`` / ``u_turn`` of a heading change [rad] (CCW > 0)."""
    deg = float(np.degrees(wrap(delta_rad)))
    if abs(deg) < through_deg:
        return "through"
    if abs(deg) > 150.0:
        return "u_turn"
    return "left" if deg > 0 else "right"


def _end_heading(c: np.ndarray, at_end: bool, span_m: float = 10.0) -> float:
    s = arc_length(c)
    if at_end:
        part = c[s >= s[-1] - span_m]
    else:
        part = c[s <= span_m]
    if len(part) < 2:
        part = c
    d = part[-1] - part[0]
    return float(np.arctan2(d[1], d[0]))


def movements(smp: Samples, labels: np.ndarray, lanes: list[InferredLane], *,
              min_dwell_s: float = 1.0) -> list[Movement]:
    """Movements of the samples ``smp`` whose inferred lane is ``labels`` (−1: none)."""
    n = len(labels)
    if n == 0:
        return []
    new_track = np.r_[True, (smp.track[1:] != smp.track[:-1]) | (smp.segment[1:] != smp.segment[:-1])]
    ok = labels >= 0
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return []
    lab = labels[idx]
    trk = np.cumsum(new_track)[idx]
    brk = np.r_[True, (trk[1:] != trk[:-1]) | (lab[1:] != lab[:-1])]
    starts = np.flatnonzero(brk)
    ends = np.r_[starts[1:], idx.size] - 1
    dur = smp.t[idx[ends]] - smp.t[idx[starts]]
    stable = dur >= min_dwell_s
    starts, ends = starts[stable], ends[stable]
    run_track = trk[starts]
    first = np.r_[True, run_track[1:] != run_track[:-1]]
    last = np.r_[run_track[1:] != run_track[:-1], True]
    entry_runs = np.flatnonzero(first)
    exit_runs = np.flatnonzero(last)
    heads_end = [_end_heading(lane.centreline_m, True) for lane in lanes]
    heads_start = [_end_heading(lane.centreline_m, False) for lane in lanes]
    groups: dict[tuple[int, int], list[tuple[int, int, int, int]]] = {}
    for a, b in zip(entry_runs, exit_runs, strict=True):
        e_lane = int(lab[starts[a]])
        x_lane = int(lab[starts[b]])
        groups.setdefault((e_lane, x_lane), []).append((int(idx[ends[a]]), int(idx[starts[b]]),
                                                        int(idx[starts[a]]), int(idx[ends[b]])))
    xy = np.column_stack([smp.x, smp.y])
    out = []
    for (e_lane, x_lane), members in sorted(groups.items()):
        paths = []
        counts: dict[tuple[int, float], int] = {}
        for leave, enter, _, _ in members:
            lo = leave
            hi = max(enter, leave + 1)
            tid = smp.track[leave]
            # up to 10 m before leaving and after entering
            while lo > 0 and smp.track[lo - 1] == tid and np.hypot(*(xy[lo - 1] - xy[leave])) < 10:
                lo -= 1
            while hi + 1 < n and smp.track[hi + 1] == tid and np.hypot(*(xy[hi + 1] - xy[enter])) < 10:
                hi += 1
            p = xy[lo:hi + 1]
            paths.append(p)
            key = (int(smp.segment[leave]), float(np.floor(smp.t[leave] / INTERVAL_S) * INTERVAL_S))
            counts[key] = counts.get(key, 0) + 1
        lengths = np.array([arc_length(p)[-1] if len(p) > 1 else 0.0 for p in paths])
        rep = paths[int(np.argsort(lengths, kind="stable")[len(lengths) // 2])]
        rep = resample(rep, max(1.0, (arc_length(rep)[-1] if len(rep) > 1 else 0) / 30.0))
        # the turn from the vehicles' own travel directions: entering the entry lane → leaving
        # the exit lane (curved lanes included), median over the vehicles
        deltas = wrap(np.array([smp.theta[last] - smp.theta[first]
                                for _, _, first, last in members]))
        delta = float(np.arctan2(np.median(np.sin(deltas)), np.median(np.cos(deltas))))
        if not np.isfinite(delta):
            delta = heads_start[x_lane] - heads_end[e_lane]
        out.append(Movement(e_lane, x_lane, turn_name(delta),
                            len(members), rep, counts,
                            [int(smp.track[leave]) for leave, _, _, _ in members]))
    return out
