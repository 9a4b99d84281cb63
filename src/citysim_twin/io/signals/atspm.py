"""ATSPM high-resolution controller event logs (CSV or Parquet) → a :class:`Timeline`.

Columns (names matched case- and punctuation-insensitively): a timestamp (``Timestamp``: ISO
date-time, or seconds), the controller (``SignalID`` / ``DeviceId``; optional when there is
one), the event code (``EventCode``) and its parameter (``EventParam``: the phase or overlap
number). Event codes follow the Indiana hi-resolution enumeration (Sturdevant et al., 2012):

=========  =================================================  ======================
code       meaning                                            state of the movement
=========  =================================================  ======================
1          phase begin green                                  ``g``
8          phase begin yellow clearance                       ``y``
10         phase begin red clearance                          ``r``
11         phase end red clearance                            ``r``
61, 62     overlap begin green, begin trailing green          ``g``
63         overlap begin yellow                               ``y``
64, 65, 66 overlap begin red clearance, off (red), dark       ``r``
=========  =================================================  ======================

Every other code of 0–255 is read and ignored for states (pedestrian 21–23, coordination
131/150/151, detectors 81/82 …) and counted in the notes; a code outside 0–255 or a parameter
that is not a phase number (1–16) is a problem naming row and column. Phases and overlaps map to
movements with the scenario's ``[signals.nema]`` (NEMA dual-ring defaults; an overlap wins over
a phase for the same movement). Time zero is the log's first record; before a phase's first
event its state is the one that event ends (red before a begin-green, green before a
begin-yellow, …). Records are sorted stably by time (ATSPM's own queries order events by
timestamp: a stored or exported log need not be; the count of records moved is said in a
warning); an 'end red clearance' (11) at the instant of another state event of its phase is an
end mark and left out; two different states of one phase or overlap at one instant are an
error naming both rows.
"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.signals.log import same_time_problems, time_order
from citysim_twin.io.signals.timeline import Interval, Timeline, intervals_from_changes
from citysim_twin.scenario import SignalFormat

PHASE_STATE = {1: "g", 8: "y", 10: "r", 11: "r"}
OVERLAP_STATE = {61: "g", 62: "g", 63: "y", 64: "r", 65: "r", 66: "r"}
STATE_BEFORE = {"g": "r", "y": "g", "r": "y"}
"""State of a movement before its first logged event, from that event's state."""
COLUMN_NAMES = {
    "timestamp": ("timestamp", "time", "timestamps", "eventtime"),
    "device": ("signalid", "deviceid", "device", "locationidentifier", "signal"),
    "code": ("eventcode", "eventid", "code"),
    "param": ("eventparam", "eventparameter", "parameter", "param"),
}
MAX_PARAM = 16


def _key(name: str) -> str:
    return re.sub(r"[^a-z0-9]", "", str(name).lower())


def looks_like_atspm(header: list[str]) -> bool:
    """Whether a header has an event-code and an event-parameter column."""
    keys = {_key(h) for h in header}
    return bool(keys & set(COLUMN_NAMES["code"])) and bool(keys & set(COLUMN_NAMES["param"]))


def _read_table(path: Path, source: str) -> pd.DataFrame:
    """The log as a table: timestamps and devices as text, codes and parameters as the parser
    finds them (numbers when they all are)."""
    options = {"keep_default_na": False, "skipinitialspace": True, "encoding": "utf-8-sig"}
    try:
        if path.suffix.lower() in (".parquet", ".pq"):
            table = pd.read_parquet(path)
        else:
            header = pd.read_csv(path, nrows=0, **options).columns
            text = {c: str for c in header if _key(c) in COLUMN_NAMES["timestamp"]
                    + COLUMN_NAMES["device"]}
            table = pd.read_csv(path, dtype=text, **options)
    except (OSError, UnicodeDecodeError, ValueError, pd.errors.ParserError) as exc:
        raise UserInputError(f"{source}: cannot read ATSPM event log: {exc}") from None
    for col in table.columns:
        if _key(col) in COLUMN_NAMES["timestamp"] + COLUMN_NAMES["device"]:
            table[col] = table[col].astype(str).str.strip()
    return table


def _columns(table: pd.DataFrame, source: str) -> dict[str, str]:
    found: dict[str, str] = {}
    for role, names in COLUMN_NAMES.items():
        for col in table.columns:
            if _key(col) in names and role not in found:
                found[role] = str(col)
    missing = [r for r in ("timestamp", "code", "param") if r not in found]
    if missing:
        raise DataValidationError([Problem(
            source, f"missing column: {role} (one of {', '.join(COLUMN_NAMES[role])}; have "
            f"{', '.join(map(str, table.columns))})") for role in missing])
    return found


def _seconds(text: pd.Series, file_rows: np.ndarray, source: str, column: str,
             problems: list[Problem]) -> np.ndarray:
    """Timestamps as seconds from the first record (numbers are seconds, else date-times)."""
    numbers = pd.to_numeric(text, errors="coerce") if len(text) and _numeric(text.iloc[0]) \
        else None
    if numbers is not None and numbers.notna().all():
        values = numbers.to_numpy(float)
    else:
        stamps = pd.to_datetime(text, errors="coerce")  # one format, inferred: fast
        if stamps.isna().any():
            stamps = pd.to_datetime(text, errors="coerce", format="mixed")
        values = ((stamps - stamps.min()).dt.total_seconds()).to_numpy(float)
    bad = np.flatnonzero(~np.isfinite(values))
    problems += [Problem(source, f"{text.iloc[i]!r} is not a timestamp", int(file_rows[i]), column)
                 for i in bad[:25]]
    if len(values) and not len(bad):
        values = values - values.min()
    return values


def _numeric(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _integers(text: pd.Series, file_rows: np.ndarray, lo: int, hi: int, what: str, source: str,
              column: str, problems: list[Problem]) -> np.ndarray:
    numbers = (text if pd.api.types.is_numeric_dtype(text)
               else pd.to_numeric(text, errors="coerce")).to_numpy(float)
    ok = np.isfinite(numbers) & (numbers == np.round(numbers)) & (numbers >= lo) & (numbers <= hi)
    problems += [Problem(source, f"{str(text.iloc[i])[:40]!r} is not {what} ({lo}-{hi})",
                         int(file_rows[i]),
                         column)
                 for i in np.flatnonzero(~ok)[:25]]
    return np.where(ok, numbers, -1).astype(np.int64)


def read_atspm(path: str | Path, signal_format: SignalFormat | None = None) -> tuple[Timeline, dict]:
    """The timeline of an ATSPM event log (see the module docstring) and notes for the report
    (device, event counts, ignored codes, unmapped phases)."""
    fmt = signal_format or SignalFormat()
    source = display_path(path)
    table = _read_table(Path(path), source)
    if not len(table):
        raise DataValidationError([Problem(source, "no event after the header line", 1)])
    cols = _columns(table, source)
    nema = fmt.nema
    notes: dict = {}
    if "device" in cols:
        devices = sorted(str(d) for d in pd.unique(table[cols["device"]]))
        want = nema.device
        if want is None and len(devices) > 1:
            raise DataValidationError([Problem(
                source, f"the log has {len(devices)} controllers ({', '.join(devices[:10])}); "
                "choose one with [signals.nema] device", column=cols["device"])])
        want = want if want is not None else devices[0]
        if want not in devices:
            raise DataValidationError([Problem(
                source, f"[signals.nema] device = {want!r} is not in the log (has "
                f"{', '.join(devices[:10])})", column=cols["device"])])
        rows = np.flatnonzero(table[cols["device"]].to_numpy() == want)
        notes["device"] = want
    else:
        rows = np.arange(len(table))
    part = table.iloc[rows]
    file_rows = rows + 1
    problems: list[Problem] = []
    times = _seconds(part[cols["timestamp"]], file_rows, source, cols["timestamp"], problems)
    codes = _integers(part[cols["code"]], file_rows, 0, 255, "an event code", source, cols["code"],
                      problems)
    params = _integers(part[cols["param"]], file_rows, 0, 255, "an event parameter", source,
                       cols["param"], problems)
    state_event = np.isin(codes, list(PHASE_STATE) + list(OVERLAP_STATE))
    bad_param = np.flatnonzero(state_event & ((params < 1) | (params > MAX_PARAM)))
    problems += [Problem(source, f"event {codes[i]} needs a phase/overlap number 1-{MAX_PARAM}, got "
                         f"{part[cols['param']].iloc[i]!r}", int(file_rows[i]), cols["param"])
                 for i in bad_param[:25]]
    if problems:
        raise DataValidationError(problems)
    order = time_order(times, source, "events")
    times, codes, params, file_rows = times[order], codes[order], params[order], file_rows[order]
    state_event = state_event[order]
    live = _live_state_events(times, codes, params, file_rows, cols["param"], source)
    end_s = float(times.max()) if len(times) else 0.0
    driver = {m: ("phase", int(k)) for k, m in nema.phases.items()}
    driver |= {m: ("overlap", int(k)) for k, m in nema.overlaps.items()}
    unmapped = [m for m in fmt.movements if m not in driver]
    if unmapped:
        raise DataValidationError([Problem(
            source, f"movement(s) {', '.join(unmapped)} have no NEMA phase or overlap; map them "
            "in [signals.nema] phases / overlaps")])
    intervals: dict[str, list[Interval]] = {}
    columns: dict[str, str] = {}
    for m in fmt.movements:
        kind, number = driver[m]
        table_of = PHASE_STATE if kind == "phase" else OVERLAP_STATE
        pick = np.flatnonzero(np.isin(codes, list(table_of)) & (params == number) & live)
        columns[m] = f"{cols['param']} ({kind} {number})"
        if not len(pick):
            intervals[m] = []
            continue
        states = [table_of[int(c)] for c in codes[pick]]
        first = [Interval(0.0, float(times[pick[0]]), STATE_BEFORE[states[0]], 0)] \
            if times[pick[0]] > 0 else []
        changes = intervals_from_changes(times[pick], states, file_rows[pick].tolist(), end_s)
        if first and changes and changes[0].state == first[0].state:
            changes[0] = Interval(0.0, changes[0].end_s, changes[0].state, changes[0].row)
            first = []
        intervals[m] = first + changes
    used = set(driver.values())
    phase_events = np.isin(codes, list(PHASE_STATE))
    overlap_events = np.isin(codes, list(OVERLAP_STATE))
    notes["unused_phases"] = sorted({int(p) for p in params[phase_events]}
                                      - {n for k, n in used if k == "phase"})
    notes["unused_overlaps"] = sorted({int(p) for p in params[overlap_events]}
                                        - {n for k, n in used if k == "overlap"})
    notes["events"] = int(len(codes))
    notes["ignored_codes"] = {str(c): n for c, n in sorted(Counter(
        codes[~state_event].tolist()).items())}
    notes["coordination_pattern_changes"] = int(np.sum(codes == 131))
    return Timeline(tuple(fmt.movements), intervals, source, columns), notes



def _live_state_events(times: np.ndarray, codes: np.ndarray, params: np.ndarray,
                       file_rows: np.ndarray, column: str, source: str) -> np.ndarray:
    """Which events (sorted by time) set a state: a phase's (or overlap's) 'end red clearance'
    (11) at the same instant as another of its state events only marks the end of the red and
    is left out. Two different states for one phase or overlap at one instant are an error
    naming both rows."""
    kind = np.where(np.isin(codes, list(PHASE_STATE)), 0,
                    np.where(np.isin(codes, list(OVERLAP_STATE)), 1, -1))
    idx = np.flatnonzero(kind >= 0)
    events = pd.DataFrame({"t": times[idx], "k": kind[idx], "p": params[idx],
                           "sets": codes[idx] != 11})
    others = events.groupby(["t", "k", "p"])["sets"].transform("sum").to_numpy()
    idx = idx[events["sets"].to_numpy() | (others == 0)]
    live = np.zeros(len(codes), bool)
    live[idx] = True
    names = np.array([f"{column} ({'phase' if kind[i] == 0 else 'overlap'} {params[i]})"
                      for i in idx], dtype=object)
    values = np.array([(PHASE_STATE if kind[i] == 0 else OVERLAP_STATE)[int(codes[i])]
                       for i in idx], dtype=object)
    problems = same_time_problems(source, times[idx], names, values, file_rows[idx])
    if problems:
        raise DataValidationError(problems)
    return live
