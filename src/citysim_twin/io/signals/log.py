"""The signal log every reader produces: one row per change of any movement's state.

:class:`SignalLog` is the interval table the build and the replay consume (``start_frame``
[frames, the trajectories' clock], ``duration_s`` [s], one ``r``/``y``/``g`` state per
movement). :func:`validate_signal_log` checks one in memory: states, durations (positive, at
most :data:`MAX_EVENT_S`), continuity (each event starts where the previous one ended, within
:data:`CONTINUITY_TOLERANCE_FRAMES`).
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, UserInputError
from citysim_twin.scenario import DEFAULT_SIGNAL_COLUMNS
from citysim_twin.units import CITYSIM_FPS

logger = logging.getLogger(__name__)

START_COLUMN = "startFrame"
DURATION_COLUMN = "eventDuration"
CONFIDENCE_COLUMN = "confidence"
"""Optional last column of a CitySim CSV: confidence of each event in [0, 1] (inferred logs)."""
SIGNAL_STATES = ("r", "y", "g")
CONTINUITY_TOLERANCE_FRAMES = 1.0
"""Allowed mismatch [frames] between an event's start and the previous event's end."""
MAX_EVENT_S = 86_400.0
"""Longest accepted signal event [s] (one day): longer is a corrupt row, not a timing."""


@dataclass(frozen=True, eq=False)
class SignalLog:
    """Signal events of one recording.

    ``start_frame`` (n,) int64 [frames]; ``duration_s`` (n,) float64 [s]; ``movements`` the 8
    movement names; ``states`` (n, 8) array of ``'r'``/``'y'``/``'g'``; ``fps`` [frames/s].
    """

    start_frame: np.ndarray
    duration_s: np.ndarray
    movements: tuple[str, ...] = DEFAULT_SIGNAL_COLUMNS
    states: np.ndarray = field(default_factory=lambda: np.empty((0, 8), dtype="<U1"))
    fps: float = CITYSIM_FPS
    source: str = ""
    confidence: np.ndarray | None = None
    """Optional (n,) confidence of each event in [0, 1] (a log inferred from trajectories)."""

    def __post_init__(self):
        object.__setattr__(self, "start_frame", np.asarray(self.start_frame, np.int64))
        object.__setattr__(self, "duration_s", np.asarray(self.duration_s, np.float64))
        states = np.asarray(self.states).astype(str).reshape(-1, len(self.movements))
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "movements", tuple(self.movements))
        n = len(self.start_frame)
        if len(self.duration_s) != n or len(states) != n:
            raise ValueError("start_frame, duration_s and states must have the same length")
        if self.confidence is not None:
            confidence = np.asarray(self.confidence, np.float64).reshape(-1)
            if len(confidence) != n:
                raise ValueError("confidence must have one value per event")
            object.__setattr__(self, "confidence", confidence)

    def __len__(self) -> int:
        return len(self.start_frame)

    @property
    def end_frame(self) -> np.ndarray:
        """Frame at which each event ends (start + duration·fps) [frames, float]."""
        return self.start_frame + self.duration_s * self.fps

    @property
    def span_frames(self) -> tuple[float, float]:
        """(first start, last end) [frames]; (0, 0) when empty."""
        if not len(self):
            return (0.0, 0.0)
        return float(self.start_frame[0]), float(self.end_frame[-1])

    def state_strings(self) -> list[str]:
        """Each event's eight states as one string in ``movements`` order, e.g. ``'rgrrrgrr'``."""
        return ["".join(row) for row in self.states]

    def event_index(self, frame) -> np.ndarray:
        """Index of the event in force at ``frame`` (scalar or array); −1 outside the log."""
        f = np.asarray(frame, np.float64)
        idx = np.searchsorted(self.start_frame, f, side="right") - 1
        if not len(self):
            return np.full(f.shape, -1, dtype=np.int64)
        inside = (idx >= 0) & (f < self.end_frame[np.clip(idx, 0, None)])
        return np.where(inside, idx, -1)

    def state_at(self, frame) -> np.ndarray:
        """States (8,) at a frame, or (m, 8) for an array of frames; ValueError outside the log."""
        idx = self.event_index(frame)
        if np.any(idx < 0):
            first, last = self.span_frames
            bad = np.atleast_1d(np.asarray(frame))[np.atleast_1d(idx) < 0][0]
            raise ValueError(
                f"{self.source or 'signal log'}: frame {bad} is outside the logged span "
                f"[{first:g}, {last:g})"
            )
        return self.states[idx]

    def describe(self) -> dict:
        """Counts for reports."""
        first, last = self.span_frames
        return {
            "events": len(self),
            "movements": list(self.movements),
            "first_frame": first,
            "end_frame": last,
            "duration_s": (last - first) / self.fps if len(self) else 0.0,
            "source": self.source,
        }


def continuity_problems(source: str, starts: np.ndarray, durations: np.ndarray,
                        fps: float, rows: np.ndarray | None = None) -> list[Problem]:
    """One problem per event that does not start where the previous one ended (``rows``: each
    event's 1-based file row, default its position + 1)."""
    problems = []
    rows = np.arange(1, len(starts) + 1) if rows is None else rows
    expected_next = starts[:-1] + durations[:-1] * fps
    gap = starts[1:] - expected_next
    for i in np.flatnonzero(np.abs(gap) > CONTINUITY_TOLERANCE_FRAMES):
        problems.append(Problem(
            source,
            f"event starts at frame {int(starts[i + 1])} but the previous event (row "
            f"{int(rows[i])}) ends at frame {expected_next[i]:.2f} ({gap[i]:+.2f} frames; "
            f"tolerance {CONTINUITY_TOLERANCE_FRAMES:g})",
            int(rows[i + 1]), START_COLUMN,
        ))
    return problems


def time_order(times: np.ndarray, source: str, what: str = "rows") -> np.ndarray:
    """The stable order of rows by ``times`` (rows at the same time keep their file order).
    Controller and state-change logs often come unsorted: sorting is said in a warning with
    the count of rows moved, not refused."""
    order = np.argsort(np.asarray(times), kind="stable")
    moved = int(np.count_nonzero(order != np.arange(len(order))))
    if moved:
        logger.warning("%s: %d of %d %s out of time order, sorted by time (rows at the same "
                       "time keep their file order)", source, moved, len(order), what)
    return order


def same_time_problems(source: str, times: np.ndarray, heads: np.ndarray, values: np.ndarray,
                       rows: np.ndarray, when: str = "{:g} s", max_problems: int = 25
                       ) -> list[Problem]:
    """One problem per signal head given two different states at the same instant: event
    ``i`` says head (column name) ``heads[i]`` shows ``values[i]`` from ``times[i]`` (shown
    with ``when``), read from file row ``rows[i]``; both rows are named. Repeated equal values
    are fine."""
    table = pd.DataFrame({"t": times, "h": heads, "v": values, "r": rows})
    ties = table[table.duplicated(["t", "h"], keep=False)]
    problems: list[Problem] = []
    for (t, head), group in ties.groupby(["t", "h"], sort=True):
        first = group.iloc[0]
        other = group[group["v"] != first["v"]]
        if len(other) and len(problems) < max_problems:
            second = other.iloc[0]
            problems.append(Problem(
                source, f"{head} is given two states at the same time ({when.format(t)}): {first['v']!r} "
                f"in row {int(first['r'])} and {second['v']!r} in row {int(second['r'])}",
                int(second["r"]), str(head)))
    return problems


def duration_problem(source: str, text: str, value: float | None, row: int) -> Problem | None:
    """The problem of one event duration [s] (``None`` when it is fine)."""
    if value is None or value <= 0:
        return Problem(source, f"{text!r} is not a positive duration [s]", row, DURATION_COLUMN)
    if value > MAX_EVENT_S:
        return Problem(source, f"{text!r} s is longer than the longest accepted signal event "
                       f"({MAX_EVENT_S:g} s = one day)", row, DURATION_COLUMN)
    return None


def validate_signal_log(log: SignalLog) -> list[Problem]:
    """Problems of an in-memory log (states, durations, continuity); empty when valid."""
    source = log.source or "signal log"
    problems = [
        Problem(source, f"unknown signal state {s!r}", int(i) + 1, log.movements[j])
        for i, j in zip(*np.nonzero(~np.isin(log.states, SIGNAL_STATES)), strict=True)
        for s in [log.states[i, j]]
    ]
    problems += [
        Problem(source, f"non-positive duration {log.duration_s[i]!r}", int(i) + 1,
                DURATION_COLUMN)
        for i in np.flatnonzero(~(log.duration_s > 0))
    ]
    if log.confidence is not None:
        problems += [Problem(source, f"confidence {log.confidence[i]!r} is not in [0, 1]",
                             int(i) + 1, CONFIDENCE_COLUMN)
                     for i in np.flatnonzero(~((log.confidence >= 0) & (log.confidence <= 1)))]
    return problems + continuity_problems(source, log.start_frame, log.duration_s, log.fps)


def csv_rows(path: Path, source: str) -> list[list[str]]:
    """The non-blank rows of a UTF-8 signal CSV (a BOM is fine). Bytes that are not UTF-8 are
    refused naming the data row (1-based, the header excluded) where they are; an empty file and
    a header of one cell holding ``;`` or tabs (another delimiter) are refused too."""
    try:
        data = Path(path).read_bytes()
    except OSError as exc:
        raise UserInputError(f"{source}: cannot read signal file: {exc.strerror or exc}") from None
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        row = data[:exc.start].count(b"\n")
        raise DataValidationError([Problem(
            source, f"byte 0x{data[exc.start]:02x} is not UTF-8 (save the file as UTF-8)",
            row=row if row > 0 else None)]) from None
    rows = [r for r in csv.reader(io.StringIO(text)) if any(c.strip() for c in r)]
    if not rows:
        raise DataValidationError([Problem(source, "empty signal file (no header)")])
    if len(rows[0]) == 1:
        for sep, name in ((";", "semicolons"), ("\t", "tabs")):
            if sep in rows[0][0]:
                raise DataValidationError([Problem(
                    source, f"the header's columns are separated by {name}; signal CSV files "
                    "are comma-separated")])
    return rows
