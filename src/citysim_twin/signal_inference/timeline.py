"""Movement timelines → one CitySim interval log (official layout) and its confidence table.

The log has one row per change of any movement, on the frame clock of the trajectories
(``startFrame`` = round(t·fps)); *unknown* is written as ``r`` (the official layout has no such
state) and marked by confidence 0 in the table beside it, which has the same rows and a
confidence in [0, 1] per movement.
"""

from __future__ import annotations

import csv
import io

import numpy as np

from citysim_twin.io.signals import DURATION_COLUMN, START_COLUMN, SignalLog
from citysim_twin.signal_inference.intervals import Piece

UNKNOWN = "unknown"


def _state_at(pieces: list[Piece], t: float) -> tuple[str, float]:
    for p in pieces:
        if p.start <= t < p.end:
            return p.state, p.confidence
    return UNKNOWN, 0.0


def assemble(timelines: dict[str, list[Piece]], movements: tuple[str, ...],
             frame_span: tuple[int, int], fps: float, source: str) -> tuple[SignalLog, np.ndarray]:
    """(log, confidence (n, 8)) of the movements' timelines over ``frame_span`` [first, end)."""
    first, end = frame_span
    bounds = {first, end}
    for pieces in timelines.values():
        for p in pieces:
            for t in (p.start, p.end):
                f = int(round(t * fps))
                if first < f < end:
                    bounds.add(f)
    frames = sorted(bounds)
    rows: list[list[str]] = []
    conf: list[list[float]] = []
    starts: list[int] = []
    for f0, f1 in zip(frames[:-1], frames[1:], strict=True):
        mid = (f0 + f1) / 2.0 / fps
        cells = [_state_at(timelines.get(m, []), mid) for m in movements]
        states = ["r" if s == UNKNOWN else s for s, _ in cells]
        confidence = [0.0 if s == UNKNOWN else c for s, c in cells]
        if rows and states == rows[-1] and confidence == conf[-1]:
            continue
        starts.append(f0)
        rows.append(states)
        conf.append(confidence)
    edges = np.array([*starts, end], np.int64)
    log = SignalLog(edges[:-1], np.diff(edges) / fps, movements,
                    np.array(rows, dtype="<U1").reshape(-1, len(movements)), fps, source)
    return log, np.array(conf, float).reshape(-1, len(movements))


def confidence_csv(log: SignalLog, confidence: np.ndarray) -> str:
    """The confidence table: ``startFrame,eventDuration,<movements>`` with values in [0, 1]."""
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([START_COLUMN, DURATION_COLUMN, *log.movements])
    for start, dur, row in zip(log.start_frame, log.duration_s, confidence, strict=True):
        writer.writerow([int(start), repr(float(dur)), *(f"{c:.2f}" for c in row)])
    return out.getvalue()
