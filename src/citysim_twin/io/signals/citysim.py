"""CitySim signal-timing CSV: read (with a per-site format), validate, write, query.

Official layout: one row per change of any signal; ``startFrame`` [frames, same clock as the
trajectories' ``frameNum``], ``eventDuration`` [s], then eight movement columns
``SBL SBT WBL WBT NBL NBT EBL EBT`` holding ``r``/``y``/``g``. A site's
:class:`~citysim_twin.scenario.SignalFormat` may rename the columns, map other state codes
(e.g. digits) to r/y/g, or put all eight states in one 8-character string column.

Validation collects every problem (missing/unknown columns, bad numbers, unknown states,
non-positive durations, broken continuity: each event must start where the previous one ended,
within one frame) and raises one :class:`~citysim_twin.errors.DataValidationError`.
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from citysim_twin.errors import (
    DataValidationError,
    Problem,
    UserInputError,
    display_path,
)
from citysim_twin.fileio import atomic_write_text
from citysim_twin.scenario import DEFAULT_SIGNAL_COLUMNS, SignalFormat
from citysim_twin.units import CITYSIM_FPS

logger = logging.getLogger(__name__)

START_COLUMN = "startFrame"
DURATION_COLUMN = "eventDuration"
SIGNAL_STATES = ("r", "y", "g")
CONTINUITY_TOLERANCE_FRAMES = 1.0
"""Allowed mismatch [frames] between an event's start and the previous event's end."""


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

    def __post_init__(self):
        object.__setattr__(self, "start_frame", np.asarray(self.start_frame, np.int64))
        object.__setattr__(self, "duration_s", np.asarray(self.duration_s, np.float64))
        states = np.asarray(self.states).astype(str).reshape(-1, len(self.movements))
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "movements", tuple(self.movements))
        n = len(self.start_frame)
        if len(self.duration_s) != n or len(states) != n:
            raise ValueError("start_frame, duration_s and states must have the same length")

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


def _parse_int(text: str) -> int | None:
    try:
        value = float(text)
    except ValueError:
        return None
    if not np.isfinite(value) or value != int(value):
        return None
    return int(value)


def _parse_float(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if np.isfinite(value) else None


def _map_state(code: str, fmt: SignalFormat) -> str | None:
    code = code.strip()
    if code in fmt.states:
        return fmt.states[code]
    if code.lower() in fmt.states:
        return fmt.states[code.lower()]
    return None


def read_signal_log(
    path: str | Path, signal_format: SignalFormat | None = None, *, fps: float = CITYSIM_FPS
) -> SignalLog:
    """Read and validate a signal-timing CSV (see the module docstring).

    ``signal_format`` defaults to the official layout. Raises
    :class:`~citysim_twin.errors.DataValidationError` listing every problem with row and column.
    """
    fmt = signal_format or SignalFormat()
    source = display_path(path)
    try:
        text = Path(path).read_text(encoding="utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise UserInputError(f"{source}: cannot read signal file: {exc}") from None
    rows = list(csv.reader(io.StringIO(text)))
    rows = [r for r in rows if any(cell.strip() for cell in r)]
    if not rows:
        raise DataValidationError([Problem(source, "empty signal file (no header)")])
    header = [h.strip() for h in rows[0]]
    problems: list[Problem] = []

    state_columns = list(fmt.columns) if fmt.layout == "columns" else [fmt.string_column]
    expected = [START_COLUMN, DURATION_COLUMN, *state_columns]
    for col in expected:
        if col not in header:
            problems.append(Problem(source, f"missing column (expected {', '.join(expected)})",
                                    column=col))
    for i, col in enumerate(header):
        if col not in expected and not (col == "" or col.startswith("Unnamed")):
            problems.append(Problem(source, f"unknown column (expected {', '.join(expected)})",
                                    column=col))
        elif col == "" and any(len(r) > i and r[i].strip() for r in rows[1:]):
            problems.append(Problem(source, "values in a column without a name", column=f"#{i + 1}"))
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        problems.append(Problem(source, f"duplicate column(s) {', '.join(dup)}"))
    if problems:
        raise DataValidationError(problems)

    pos = {col: header.index(col) for col in expected}
    n_mov = len(fmt.movements)
    starts = np.zeros(len(rows) - 1, np.int64)
    durations = np.zeros(len(rows) - 1, np.float64)
    states = np.full((len(rows) - 1, n_mov), "r", dtype="<U1")
    for r, cells in enumerate(rows[1:]):
        row = r + 1  # 1-based data row

        def cell(col: str, cells=cells) -> str:
            i = pos[col]
            return cells[i].strip() if i < len(cells) else ""

        start = _parse_int(cell(START_COLUMN))
        if start is None or start < 0:
            problems.append(Problem(source, f"{cell(START_COLUMN)!r} is not a frame number "
                                    "(non-negative integer)", row, START_COLUMN))
        else:
            starts[r] = start
        dur = _parse_float(cell(DURATION_COLUMN))
        if dur is None or dur <= 0:
            problems.append(Problem(source, f"{cell(DURATION_COLUMN)!r} is not a positive "
                                    "duration [s]", row, DURATION_COLUMN))
        else:
            durations[r] = dur
        if fmt.layout == "columns":
            codes = [(col, cell(col)) for col in fmt.columns]
        else:
            string = cell(fmt.string_column)
            if len(string) != n_mov:
                problems.append(Problem(source, f"state string {string!r} must have {n_mov} "
                                        "characters", row, fmt.string_column))
                continue
            codes = [(fmt.string_column, ch) for ch in string]
        for j, (col, code) in enumerate(codes):
            state = _map_state(code, fmt)
            if state is None:
                known = ", ".join(sorted(fmt.states))
                where = col if fmt.layout == "columns" else f"{col}[{j + 1}] ({fmt.movements[j]})"
                problems.append(Problem(source, f"unknown signal state {code!r} (known: {known})",
                                        row, where))
            else:
                states[r, j] = state

    if not problems:
        problems += _continuity_problems(source, starts, durations, fps)
    if problems:
        raise DataValidationError(problems)
    logger.debug("%s: %d signal events", source, len(starts))
    return SignalLog(starts, durations, tuple(fmt.movements), states, fps, source)


def _continuity_problems(source, starts, durations, fps) -> list[Problem]:
    problems = []
    expected_next = starts[:-1] + durations[:-1] * fps
    gap = starts[1:] - expected_next
    for i in np.flatnonzero(np.abs(gap) > CONTINUITY_TOLERANCE_FRAMES):
        row = int(i) + 2
        problems.append(Problem(
            source,
            f"event starts at frame {int(starts[i + 1])} but the previous event (row {row - 1}) "
            f"ends at frame {expected_next[i]:.2f} ({gap[i]:+.2f} frames; tolerance "
            f"{CONTINUITY_TOLERANCE_FRAMES:g})",
            row, START_COLUMN,
        ))
    return problems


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
    return problems + _continuity_problems(source, log.start_frame, log.duration_s, log.fps)


def format_signal_csv(log: SignalLog) -> str:
    """The official CSV text of a log (``startFrame,eventDuration,<8 movements>``)."""
    problems = validate_signal_log(log)
    if problems:
        raise DataValidationError(problems)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow([START_COLUMN, DURATION_COLUMN, *log.movements])
    for start, dur, row in zip(log.start_frame, log.duration_s, log.states, strict=True):
        writer.writerow([int(start), repr(float(dur)), *row.tolist()])
    return out.getvalue()


def write_signal_log(path: str | Path, log: SignalLog) -> Path:
    """Write a log in the official format, atomically; the log is validated first."""
    return atomic_write_text(path, format_signal_csv(log))
