"""State-change logs → a :class:`Timeline`: one row per change, a time, then one state per light.

Two layouts:

- **SinD** (the SinD drone dataset's traffic-light files): ``RawFrameID``, ``timestamp(ms)``
  [ms], then one column per light (``Traffic light 1`` …) with the codes ``0`` red, ``1`` green,
  ``3`` yellow;
- **generic**: a first column ``time`` (or ``time_s``, ``t``, ``timestamp``) in seconds or as
  date-times, then one column per light.

Lights map to movements with the scenario's ``[signals] lights`` (light column -> movement;
default: the movement columns ``columns``); state codes with ``[signals] states`` plus the
words ``red``/``yellow``/``amber``/``green`` (and, for SinD, its digits). Columns not mapped are
ignored (listed in the notes). A light's state holds from its row's time to the next row's; the
last row marks the end of the log. SinD's ``timestamp(ms)`` is on the clock of the tracks'
``timestamp_ms`` (Format.md: both are "the time corresponding to" a frame; a real light file
starts 27.9 s in), so its times are kept as they are [s]: a light row at 27.9 s lands on the
data frame of 27.9 s, not on frame 0 (``RawFrameID`` is not used: it is offset from the data
frames in the published files). A generic log's time zero is its earliest row. Rows out of
time order are sorted stably (a warning gives the count of rows moved: neither SinD's
description nor a generic export promises an order); a light given two different states at the same time is an
error naming both rows.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, display_path
from citysim_twin.io.signals.log import csv_rows, same_time_problems, time_order
from citysim_twin.io.signals.timeline import Interval, Timeline, intervals_from_changes
from citysim_twin.scenario import SignalFormat

SIND_TIME_COLUMN = "timestamp(ms)"
SIND_FRAME_COLUMN = "RawFrameID"
SIND_STATES = {"0": "r", "1": "g", "3": "y"}
WORD_STATES = {"red": "r", "yellow": "y", "amber": "y", "green": "g", "r": "r", "y": "y", "g": "g"}
TIME_COLUMNS = ("time", "time_s", "t", "timestamp")


def is_sind(header: list[str]) -> bool:
    """Whether a header is SinD's traffic-light layout."""
    return any(h.strip().lower() == SIND_TIME_COLUMN for h in header)


def is_state_change_log(header: list[str]) -> bool:
    """Whether a header starts with a time column (generic layout) or is SinD's."""
    return is_sind(header) or (bool(header) and header[0].strip().lower() in TIME_COLUMNS)


def _header_and_rows(path: Path, source: str) -> tuple[list[str], list[list[str]]]:
    rows = csv_rows(path, source)
    if len(rows) < 2:
        raise DataValidationError([Problem(source, "no state change after the header line", 1)])
    return [h.strip() for h in rows[0]], rows[1:]


def _times(values: list[str], sind: bool, source: str, column: str,
           problems: list[Problem]) -> np.ndarray:
    series = pd.Series(values)
    numbers = pd.to_numeric(series, errors="coerce")
    if numbers.notna().all():
        seconds = numbers.to_numpy(float) / (1000.0 if sind else 1.0)
    elif sind:
        seconds = numbers.to_numpy(float)
    else:
        stamps = pd.to_datetime(series, errors="coerce", format="mixed")
        seconds = (stamps - stamps.min()).dt.total_seconds().to_numpy(float)
    bad = np.flatnonzero(~np.isfinite(seconds))
    problems += [Problem(source, f"{values[i]!r} is not a time", int(i) + 1, column)
                 for i in bad[:25]]
    if len(bad) or sind:  # SinD: the tracks' clock (module docstring)
        return seconds
    return seconds - seconds.min()


def read_state_changes(path: str | Path,
                       signal_format: SignalFormat | None = None) -> tuple[Timeline, dict]:
    """The timeline of a state-change log (see the module docstring) and notes for the report."""
    fmt = signal_format or SignalFormat()
    source = display_path(path)
    header, rows = _header_and_rows(Path(path), source)
    sind = is_sind(header)
    time_col = next(h for h in header if h.lower() == SIND_TIME_COLUMN) if sind else header[0]
    light_of = dict(fmt.lights) or {c: m for c, m in zip(fmt.columns, fmt.movements, strict=True)}
    problems = [Problem(source, f"missing light column (movement {m}; map the lights with "
                        "[signals] lights)", column=c) for c, m in light_of.items()
                if c not in header]
    if problems:
        raise DataValidationError(problems)
    served = set(light_of.values())
    problems += [Problem(source, f"no light column drives movement {m} ([signals] lights)")
                 for m in fmt.movements if m not in served]
    codes = {**WORD_STATES, **(SIND_STATES if sind else {}),
             **{k.lower(): v for k, v in fmt.states.items()}}
    pos = {h: i for i, h in enumerate(header)}

    def cell(cells: list[str], col: str) -> str:
        i = pos[col]
        return cells[i].strip() if i < len(cells) else ""

    times = _times([cell(r, time_col) for r in rows], sind, source, time_col, problems)
    file_rows = np.arange(1, len(rows) + 1)
    if not problems:  # sorted stably by time (said so); the file's rows are kept for problems
        order = time_order(times, source, "rows")
        times, file_rows, rows = times[order], file_rows[order], [rows[i] for i in order]
    per_light: dict[str, list[str]] = {}
    for col in light_of:
        states = []
        for r, cells in zip(file_rows, rows, strict=True):
            code = cell(cells, col)
            state = codes.get(code.lower())
            if state is None:
                problems.append(Problem(source, f"unknown signal state {code!r} (known: "
                                        f"{', '.join(sorted(codes))})", int(r), col))
            states.append(state or "r")
        per_light[col] = states
    if not problems:
        problems += same_time_problems(
            source, np.tile(times, len(per_light)), np.repeat(list(per_light), len(rows)),
            np.concatenate([np.array(v, dtype=object) for v in per_light.values()]),
            np.tile(file_rows, len(per_light)))
    if problems:
        raise DataValidationError(problems[:200])
    end_s = float(times[-1])
    intervals: dict[str, list[Interval]] = {}
    columns: dict[str, str] = {}
    for col, m in light_of.items():
        if m in intervals:  # two lights for one movement: they must agree (checked as rows)
            _agree(intervals[m], per_light[col], times, file_rows, source, col)
            continue
        intervals[m] = intervals_from_changes(times, per_light[col], file_rows.tolist(), end_s)
        columns[m] = col
    ignored = [h for h in header if h not in light_of and h != time_col
               and h != SIND_FRAME_COLUMN]
    notes = {"layout": "sind" if sind else "generic", "rows": len(rows), "ignored_columns": ignored}
    return Timeline(tuple(fmt.movements), intervals, source, columns), notes


def _agree(intervals: list[Interval], states: list[str], times: np.ndarray,
           file_rows: np.ndarray, source: str, column: str) -> None:
    starts = np.array([iv.start_s for iv in intervals])
    for r, (t, s) in enumerate(zip(times, states, strict=True)):
        k = max(0, int(np.searchsorted(starts, t, side="right")) - 1)
        if k < len(intervals) and intervals[k].state != s and r + 1 < len(states):
            raise DataValidationError([Problem(
                source, f"light shows {s!r} but another light of the same movement shows "
                f"{intervals[k].state!r}", int(file_rows[r]), column)])
