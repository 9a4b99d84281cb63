"""CitySim signal-timing CSV: read (with a per-site format), validate, write.

Official layout: one row per change of any signal; ``startFrame`` [frames, same clock as the
trajectories' ``frameNum``], ``eventDuration`` [s], then eight movement columns
``SBL SBT WBL WBT NBL NBT EBL EBT`` holding ``r``/``y``/``g``. A site's
:class:`~citysim_twin.scenario.SignalFormat` may rename the columns, map other state codes
(e.g. digits) to r/y/g, or put all eight states in one 8-character string column.

Rows out of ``startFrame`` order are sorted stably (a warning gives the count of rows moved):
the format does not promise an order. Two rows starting at the same frame must agree (one is
dropped, said so); different states or durations at the same start are an error naming both
rows. Validation collects every problem (missing/unknown columns, no event after the header, bad
numbers, unknown states, non-positive or absurd durations, broken continuity: each event must
start where the previous one ended, within one frame; greens of crossing movements at the same
time) and raises one :class:`~citysim_twin.errors.DataValidationError`.
"""

from __future__ import annotations

import csv
import io
import logging
from dataclasses import replace
from pathlib import Path

import numpy as np

from citysim_twin.errors import (
    DataValidationError,
    Problem,
    display_path,
)
from citysim_twin.fileio import atomic_write_text
from citysim_twin.io.signals.log import (
    CONFIDENCE_COLUMN,
    DURATION_COLUMN,
    START_COLUMN,
    SignalLog,
    continuity_problems,
    csv_rows,
    duration_problem,
    same_time_problems,
    time_order,
    validate_signal_log,
)
from citysim_twin.io.signals.timeline import Timeline
from citysim_twin.scenario import SignalFormat
from citysim_twin.units import CITYSIM_FPS

logger = logging.getLogger(__name__)

MAX_FRAME = 2**31 - 1
"""Largest start frame (the trajectories' frame numbers are int32 too)."""
INFERRED_SUFFIX = "-signal-inferred.csv"
"""Name ending of a log inferred from trajectories (``citysim-twin signals infer``)."""
INFERRED_CONFIDENCE_SUFFIX = "-signal-inferred-confidence.csv"
"""Name ending of the confidence table written beside an inferred log."""


def is_inferred_log(path: str | Path, log: SignalLog | None = None) -> bool:
    """Whether a CitySim CSV was inferred from trajectories: it has a confidence column, or its
    name (or a confidence table beside it) says so."""
    path = Path(path)
    if log is not None and log.confidence is not None:
        return True
    if path.name.endswith(INFERRED_SUFFIX):
        return True
    return path.with_name(path.name.removesuffix(".csv") + "-confidence.csv").is_file()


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
    rows = csv_rows(Path(path), source)
    header = [h.strip() for h in rows[0]]
    problems: list[Problem] = []

    state_columns = list(fmt.columns) if fmt.layout == "columns" else [fmt.string_column]
    expected = [START_COLUMN, DURATION_COLUMN, *state_columns]
    for col in expected:
        if col not in header:
            problems.append(Problem(source, f"missing column (expected {', '.join(expected)})",
                                    column=col))
    optional = [CONFIDENCE_COLUMN]
    for i, col in enumerate(header):
        if col not in expected and col not in optional and not (col == "" or col.startswith("Unnamed")):
            problems.append(Problem(source, f"unknown column (expected {', '.join(expected)})",
                                    column=col))
        elif col == "" and any(len(r) > i and r[i].strip() for r in rows[1:]):
            problems.append(Problem(source, "values in a column without a name", column=f"#{i + 1}"))
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        problems.append(Problem(source, f"duplicate column(s) {', '.join(dup)}"))
    if problems:
        raise DataValidationError(problems)
    if len(rows) < 2:
        raise DataValidationError([Problem(source, "no signal event after the header line",
                                           1, START_COLUMN)])

    pos = {col: header.index(col) for col in expected}
    n_mov = len(fmt.movements)
    starts = np.zeros(len(rows) - 1, np.int64)
    durations = np.zeros(len(rows) - 1, np.float64)
    confidence = np.zeros(len(rows) - 1, np.float64) if CONFIDENCE_COLUMN in header else None
    states = np.full((len(rows) - 1, n_mov), "r", dtype="<U1")
    for r, cells in enumerate(rows[1:]):
        row = r + 1  # 1-based data row

        def cell(col: str, cells=cells) -> str:
            i = pos[col]
            return cells[i].strip() if i < len(cells) else ""

        if confidence is not None:
            text = cells[header.index(CONFIDENCE_COLUMN)].strip() \
                if header.index(CONFIDENCE_COLUMN) < len(cells) else ""
            value = _parse_float(text)
            if value is None or not 0.0 <= value <= 1.0:
                problems.append(Problem(source, f"{text!r} is not a confidence in [0, 1]", row,
                                        CONFIDENCE_COLUMN))
            else:
                confidence[r] = value

        start = _parse_int(cell(START_COLUMN))
        if start is None or not 0 <= start <= MAX_FRAME:
            problems.append(Problem(source, f"{cell(START_COLUMN)[:40]!r} is not a frame number "
                                    f"(an integer 0 ... {MAX_FRAME})", row, START_COLUMN))
        else:
            starts[r] = start
        dur = _parse_float(cell(DURATION_COLUMN))
        bad = duration_problem(source, cell(DURATION_COLUMN), dur, row)
        if bad is not None:
            problems.append(bad)
        elif dur is not None:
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
        heads = list(fmt.columns) if fmt.layout == "columns" else [
            f"{fmt.string_column}[{j + 1}] ({m})" for j, m in enumerate(fmt.movements)]
        starts, durations, states, confidence, rows_of = _in_time_order(
            source, starts, durations, states, confidence, heads, problems)
    if not problems:
        problems += continuity_problems(source, starts, durations, fps, rows_of)
    if problems:
        raise DataValidationError(problems)
    log = SignalLog(starts, durations, tuple(fmt.movements), states, fps, source, confidence)
    conflicts = [replace(p, row=int(rows_of[p.row - 1])) if p.row else p  # the file's rows
                 for p in Timeline.from_log(log).conflict_problems()]
    if conflicts and not is_inferred_log(path, log):
        raise DataValidationError(conflicts)
    if conflicts:  # an inferred log may overlap at its uncertain edges
        logger.warning("%s: %d overlap(s) of conflicting greens, e.g. %s", source, len(conflicts),
                       conflicts[0])
    logger.debug("%s: %d signal events", source, len(starts))
    return log



def _in_time_order(source: str, starts: np.ndarray, durations: np.ndarray, states: np.ndarray,
                   confidence: np.ndarray | None, where: list[str], problems: list[Problem]
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]:
    """The events sorted stably by ``startFrame`` (said with the count of rows moved) and their
    file rows; rows starting at the same frame must agree (else a problem naming both rows,
    appended to ``problems``), repeated ones are dropped, said so. ``where``: the state column
    of each movement."""
    rows = np.arange(1, len(starts) + 1)
    order = time_order(starts, source, "signal events")
    starts, durations, states, rows = starts[order], durations[order], states[order], rows[order]
    confidence = confidence[order] if confidence is not None else None
    heads = [DURATION_COLUMN, *where]
    values = np.column_stack([durations.astype(str), states])
    problems += same_time_problems(source, np.repeat(starts, len(heads)),
                                   np.tile(heads, len(starts)), values.ravel(),
                                   np.repeat(rows, len(heads)), when="frame {:g}")
    keep = np.r_[True, starts[1:] != starts[:-1]]
    if not problems and not keep.all():
        logger.warning("%s: %d repeated signal event(s) (the same start, states and duration "
                       "as another row) dropped", source, int((~keep).sum()))
        starts, durations, states, rows = starts[keep], durations[keep], states[keep], rows[keep]
        confidence = confidence[keep] if confidence is not None else None
    return starts, durations, states, confidence, rows


def format_signal_csv(log: SignalLog) -> str:
    """The official CSV text of a log (``startFrame,eventDuration,<8 movements>``, then
    ``confidence`` when the log has one)."""
    problems = validate_signal_log(log)
    if problems:
        raise DataValidationError(problems)
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    extra = [CONFIDENCE_COLUMN] if log.confidence is not None else []
    writer.writerow([START_COLUMN, DURATION_COLUMN, *log.movements, *extra])
    for k, (start, dur, row) in enumerate(zip(log.start_frame, log.duration_s, log.states,
                                              strict=True)):
        tail = [repr(float(log.confidence[k]))] if log.confidence is not None else []
        writer.writerow([int(start), repr(float(dur)), *row.tolist(), *tail])
    return out.getvalue()


def write_signal_log(path: str | Path, log: SignalLog) -> Path:
    """Write a log in the official format, atomically; the log is validated first."""
    return atomic_write_text(path, format_signal_csv(log))
