"""A CitySim recording's own signal logs, one per trajectory segment, on the segment's clock.

:func:`segment_signal_logs` finds each segment's log (``Signals/<Name>-NN-signal.csv``, by name
or ``-NN``); :func:`read_segment_logs` reads them and applies :func:`on_segment_clock`. This is
the one place a segment's log is loaded for that segment: build, replay, sweep, plots,
``signals infer`` and ``info`` all get the same logs, shifted the same way.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, UserInputError
from citysim_twin.io.citysim import find_recording
from citysim_twin.io.signals.citysim import read_signal_log
from citysim_twin.io.signals.log import CONTINUITY_TOLERANCE_FRAMES, SignalLog

logger = logging.getLogger(__name__)

FrameSpan = tuple[float, float]
"""(first, last) frame [frames] of a segment's trajectories."""
MIN_OVERLAP_FRAMES = 1.0
"""A log overlaps its segment when they share at least this many frames [frames]."""


@dataclass(frozen=True)
class SegmentLog:
    """Segment ``segment``'s signal log read from ``path``, on the segment's clock (moved by
    ``clock_shift_frames`` [frames] from the file's ``startFrame``)."""

    segment: int
    path: Path
    log: SignalLog
    clock_shift_frames: int = 0

    def describe(self) -> dict:
        """The log's counts plus segment, file and clock shift (for reports)."""
        return self.log.describe() | {"segment": self.segment, "log": str(self.path),
                                      "clock_shift_frames": self.clock_shift_frames}


def segment_frames(tracks: pd.DataFrame) -> dict[int, FrameSpan]:
    """(first, last) frame of every segment of canonical tracks (``segment``, ``frame``)."""
    if tracks.empty:
        return {}
    bounds = tracks.groupby("segment")["frame"].agg(["min", "max"])
    return {int(k): (float(a), float(b)) for k, (a, b) in bounds.iterrows()}


def segment_signal_logs(source: str | Path, scenario) -> list[Path | None]:
    """Signal file of every segment of a CitySim recording (``None`` where there is none);
    ``source`` one trajectory file of a recording folder: its own segment's."""
    source = Path(source)
    if scenario.signal_format is None:
        return []
    if source.is_file():
        try:
            return [find_recording(source.parent, scenario).signal_for(source)]
        except UserInputError:  # not in a recording folder
            return []
    if not source.is_dir():
        return []
    recording = find_recording(source, scenario)
    logs = [recording.signal_for(f) for f in recording.trajectory_files]
    if recording.signal_files:
        for f, found in zip(recording.trajectory_files, logs, strict=True):
            if found is None:
                logger.warning("%s: none of the recording's %d signal log(s) (%s) is this "
                               "segment's (by its name or -NN); the network's programme is used",
                               f.name, len(recording.signal_files),
                               ", ".join(s.name for s in recording.signal_files[:3]))
    return logs


def on_segment_clock(slog: SignalLog, frames: FrameSpan | None, name: str
                     ) -> tuple[SignalLog, int]:
    """``slog`` on its segment's clock, and the shift [frames] applied: a log that does not
    overlap the segment's frames ``(first, last)`` at all counts from its own file's start (a
    release whose frameNum runs on across files while each log starts at 0, or the reverse), so
    it is moved to begin at the segment's first frame, with a warning. A log sharing less than
    one frame with the segment (its last event's rounded duration running past the end of the
    previous segment) does not overlap it. Overlapping logs, empty logs and ``frames=None`` are
    kept as they are."""
    if frames is None or not len(slog):
        return slog, 0
    lo, hi = slog.span_frames
    first, last = frames
    if min(hi, last + 1.0) - max(lo, first) >= MIN_OVERLAP_FRAMES:
        return slog, 0
    shift = int(round(first - lo))
    logger.warning("%s: the signal log covers frames %.0f-%.0f, the segment's trajectories "
                   "%.0f-%.0f (no overlap): taken as counting from the segment's start (shifted "
                   "by %+d frames)", name, lo, hi, first, last, shift)
    return replace(slog, start_frame=slog.start_frame + shift), shift


def read_segment_log(path: str | Path, scenario, segment: int,
                     frames: FrameSpan | None) -> SegmentLog:
    """Segment ``segment``'s log ``path`` read with the scenario's format and put on the
    segment's clock (``frames``: its trajectories' first and last frame)."""
    path = Path(path)
    slog = read_signal_log(path, scenario.signal_format, fps=scenario.fps)
    slog, shift = on_segment_clock(slog, frames, path.name)
    return SegmentLog(segment, path, slog, shift)


def read_segment_logs(source: str | Path, scenario, tracks: pd.DataFrame | Mapping[int, FrameSpan]
                      ) -> list[SegmentLog | None]:
    """Every segment's own log (``None`` where it has none), on its segment's clock: ``tracks``
    the recording's canonical tracks (or their :func:`segment_frames`). Problems of all logs are
    raised together (one :class:`~citysim_twin.errors.DataValidationError`)."""
    frames = segment_frames(tracks) if isinstance(tracks, pd.DataFrame) else dict(tracks)
    out: list[SegmentLog | None] = []
    problems: list[Problem] = []
    for seg, path in enumerate(segment_signal_logs(source, scenario)):
        if path is None:
            out.append(None)
            continue
        try:
            out.append(read_segment_log(path, scenario, seg, frames.get(seg)))
        except DataValidationError as exc:
            problems += exc.problems
            out.append(None)
    if problems:
        raise DataValidationError(problems)
    return out


def merged_segment_log(logs: list[SegmentLog]) -> SignalLog | None:
    """The segments' logs (in segment order, each on its segment's clock) as one log when they
    follow each other on one clock: each starting where the previous ended, within
    :data:`~citysim_twin.io.signals.log.CONTINUITY_TOLERANCE_FRAMES`; an event cut at a
    boundary (the same states on both sides) is joined. ``None`` when they do not (files
    whose frames each restart at 0)."""
    logs = sorted(logs, key=lambda s: s.segment)
    if len(logs) < 2 or any(not len(s.log) for s in logs):
        return None
    first = logs[0].log
    if any(s.log.movements != first.movements or s.log.fps != first.fps for s in logs):
        return None
    gaps = [b.log.span_frames[0] - a.log.span_frames[1] for a, b in zip(logs, logs[1:],
                                                                          strict=False)]
    if any(abs(g) > CONTINUITY_TOLERANCE_FRAMES for g in gaps):
        return None
    starts = np.concatenate([s.log.start_frame for s in logs])
    ends = np.concatenate([s.log.end_frame for s in logs])
    states = np.concatenate([s.log.states for s in logs])
    keep = np.r_[True, np.any(states[1:] != states[:-1], axis=1)]
    last = np.r_[np.flatnonzero(keep)[1:] - 1, len(starts) - 1]  # each run's last event
    return SignalLog(starts[keep], (ends[last] - starts[keep]) / first.fps, first.movements,
                     states[keep], first.fps,
                     f"{logs[0].path.name} ... {logs[-1].path.name} (merged)")
