"""Bounds every dataset reader checks its raw columns against, before anything is sized by them.

A single absurd cell (a coordinate of 1e300, a frame of 2^63, NaN in a position) would otherwise
travel into the site's pseudo pixel frame, the lane-inference grids and the replay's per-frame
arrays: wrap an int32 silently, or allocate gigabytes. Each reader calls :func:`check_columns`
on the columns it read from one file (rows are that file's 1-based data rows, the header
excluded), and :func:`check_tracks` guards the canonical table of any reader once more
(naming the road user and frame). A value out of bounds is a :class:`DataValidationError` naming
the file, the row, the column and the value.

=========================  ======================================================  ========
what                       valid                                                    unit
=========================  ======================================================  ========
position                   finite, |v| ≤ :data:`MAX_ABS_POSITION`, and within        file's
                           :data:`MAX_REACH_M` of the file's median (per axis)
velocity component         finite, |v| ≤ :data:`~citysim_twin.io.citysim.ranges.   m/s
                           MAX_SPEED_MS`
heading                    finite, |v| ≤ 4π (rad) or 720 (deg)                      rad/deg
size (length, width)       ≤ :data:`~citysim_twin.io.citysim.ranges.MAX_BOX_SIDE_M`  m
                           (NaN / ≤ 0: missing, filled by class)
frame / timestamp          finite, 0 ≤ v ≤ 2^53, span ≤ :data:`MAX_RECORDING_S`     frame/ms
track id                   0 ≤ v < 2^53                                             —
=========================  ======================================================  ========
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, display_path
from citysim_twin.io.citysim.ranges import MAX_BOX_SIDE_M, MAX_SPEED_MS

MAX_ABS_POSITION = 1e7
"""Largest |position| [file units] of any dataset (local frames are metres or feet from a
nearby origin; 10⁷ leaves room for a UTM northing)."""
MAX_REACH_M = 2000.0
"""Largest distance [m] of a position from the recording's median, per axis: a drone or
video recording covers well under a kilometre; beyond this a row is an outlier that would size
the site frame and the lane-inference grids."""
MAX_RECORDING_S = 24 * 3600.0
"""Longest recording [s]: a frame or timestamp span beyond it is a broken clock."""
MAX_ID = float(2**53)
"""Largest track id / frame number / timestamp (exact in a float64)."""
MAX_SHOWN = 5


@dataclass(frozen=True)
class Bound:
    """Valid range of one column: ``low`` ≤ v ≤ ``high`` [``unit``]; NaN refused unless
    ``missing_ok``."""

    low: float
    high: float
    unit: str = ""
    missing_ok: bool = False


def position(scale_m: float = 1.0) -> Bound:
    """A position column in units of ``scale_m`` metres (the median reach is checked apart)."""
    return Bound(-MAX_ABS_POSITION, MAX_ABS_POSITION, "m" if scale_m == 1.0 else "ft")


VELOCITY = Bound(-MAX_SPEED_MS, MAX_SPEED_MS, "m/s")
HEADING_RAD = Bound(-4 * np.pi, 4 * np.pi, "rad")
HEADING_DEG = Bound(-720.0, 720.0, "deg")
SIZE = Bound(-np.inf, MAX_BOX_SIDE_M, "m", missing_ok=True)
COUNTER = Bound(0.0, MAX_ID, "")
"""Track ids, frame numbers, timestamps."""
SIGNED_COUNTER = Bound(-MAX_ID, MAX_ID, "")


BOUNDS: dict[str, Bound] = {
    **dict.fromkeys(("track_id", "id", "trackId", "frame", "frame_id", "timestamp_ms"), COUNTER),
    **dict.fromkeys(("x", "y", "xCenter", "yCenter"), position()),
    **dict.fromkeys(("vx", "vy", "xVelocity", "yVelocity"), VELOCITY),
    **dict.fromkeys(("psi_rad", "yaw_rad"), HEADING_RAD),
    "heading": HEADING_DEG,
    **dict.fromkeys(("length", "width", "height"), SIZE),
}
"""The bound of each tracks column of the dataset files (same names, same meaning)."""


def _fmt(v: float | np.number) -> str:
    if isinstance(v, (int, np.integer)) or float(v).is_integer() and abs(float(v)) < 1e16:
        return str(int(v))
    return f"{float(v):.6g}"


def _rows_outside(values: np.ndarray, bound: Bound) -> np.ndarray:
    v = np.asarray(values)
    if v.dtype.kind in "iu":
        return np.flatnonzero((v < bound.low) | (v > bound.high))
    v = v.astype(np.float64, copy=False)
    with np.errstate(invalid="ignore"):
        bad = ~((v >= bound.low) & (v <= bound.high))
    if bound.missing_ok:
        bad &= ~np.isnan(v)
    return np.flatnonzero(bad)


def check_columns(source: str, cols: Mapping[str, np.ndarray | pd.Categorical],
                  bounds: Mapping[str, Bound] = BOUNDS, *, positions: tuple[str, ...] = (),
                  scale_m: float = 1.0, spans: Mapping[str, float] | None = None) -> None:
    """Refuse values of ``cols`` (columns of one file, in file order) outside ``bounds``.

    ``bounds`` default: :data:`BOUNDS`; text (categorical) columns are not checked.
    ``positions``: the position columns (also checked against :data:`MAX_REACH_M` from their
    median, in units of ``scale_m`` m); ``spans``: column → largest max − min (frame counts or
    milliseconds of :data:`MAX_RECORDING_S`). Raises :class:`DataValidationError` naming the
    file, the first rows and the columns at fault.
    """
    problems: list[Problem] = []
    for name, bound in bounds.items():
        if name not in cols or isinstance(cols[name], pd.Categorical):
            continue
        values = np.asarray(cols[name])
        bad = _rows_outside(values, bound)
        unit = f" {bound.unit}" if bound.unit else ""
        for i in bad[:MAX_SHOWN]:
            v = values[i]
            text = (f"{_fmt(v)}{unit}: outside {_fmt(bound.low)} … {_fmt(bound.high)}{unit}"
                    if not np.isnan(float(v)) else "missing value (empty or NaN); a position, "
                    "velocity, frame or id is needed in every row")
            problems.append(Problem(source, text, row=int(i) + 1, column=name))
        if len(bad) > MAX_SHOWN:
            problems.append(Problem(source, f"... {len(bad) - MAX_SHOWN} more row(s) out of "
                                    "range", column=name))
    if problems:
        raise DataValidationError(problems)
    reach = MAX_REACH_M / scale_m
    for name in positions:
        values = np.asarray(cols[name], np.float64)
        if not len(values):
            continue
        centre = float(np.median(values))
        bad = np.flatnonzero(np.abs(values - centre) > reach)
        for i in bad[:MAX_SHOWN]:
            problems.append(Problem(
                source, f"{_fmt(float(values[i]))}: {_fmt(abs(values[i] - centre))} from the "
                f"recording's median {_fmt(centre)} (more than {_fmt(reach)}; an outlier that "
                "would size the site frame)", row=int(i) + 1, column=name))
    for name, limit in (spans or {}).items():
        values = np.asarray(cols.get(name, np.zeros(0)))
        if len(values) < 2:
            continue
        lo, hi = int(np.argmin(values)), int(np.argmax(values))
        if float(values[hi]) - float(values[lo]) > limit:
            problems.append(Problem(
                source, f"{_fmt(float(values[hi]))} is {_fmt(float(values[hi] - values[lo]))} "
                f"after the first value {_fmt(float(values[lo]))} (row {lo + 1}): longer than "
                f"{MAX_RECORDING_S / 3600:g} h, a broken clock", row=hi + 1, column=name))
    if problems:
        raise DataValidationError(problems)


def check_tracks(source: str, tracks: pd.DataFrame) -> None:
    """The canonical table of a reader (local frame, metres, ``t`` [s]): positions finite and
    within :data:`MAX_REACH_M` of the median, ``t`` spanning at most :data:`MAX_RECORDING_S`,
    else :class:`DataValidationError` naming the road user and frame."""
    if tracks.empty:
        raise DataValidationError([Problem(source, "no data rows (a header only?)")])
    problems: list[Problem] = []

    def where(i: int) -> str:
        return (f"road user {int(tracks['car_id'].iat[i])} at frame "
                f"{int(tracks['frame'].iat[i])}")

    for name in ("x", "y"):
        v = tracks[name].to_numpy(np.float64)
        finite = np.isfinite(v)
        centre = float(np.median(v[finite])) if finite.any() else 0.0
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(~finite | (np.abs(v - centre) > MAX_REACH_M))
        for i in bad[:MAX_SHOWN]:
            problems.append(Problem(source, f"{where(int(i))}: position {name} = {_fmt(v[i])} m "
                                    f"(non-finite, or more than {MAX_REACH_M:g} m from the "
                                    f"median {_fmt(centre)} m)", column=name))
    t = tracks["t"].to_numpy(np.float64)
    if not np.isfinite(t).all() or float(t.max() - t.min()) > MAX_RECORDING_S:
        i = int(np.nanargmax(np.where(np.isfinite(t), t, np.inf)))
        problems.append(Problem(source, f"{where(i)}: time {_fmt(t[i])} s from the first frame "
                                f"(longer than {MAX_RECORDING_S / 3600:g} h: a broken frame "
                                "clock)", column="frame"))
    if problems:
        raise DataValidationError(problems)


_NAMED = (
    (re.compile(r"^\d+_tracks\.csv$"), "levelX (highD/inD/rounD/exiD) tracks",
     "highD's frame, id, x, y, width, height or inD/rounD/exiD's trackId, frame, xCenter, "
     "yCenter, heading"),
    (re.compile(r"^vehicle_tracks_\d+\.csv$"), "INTERACTION vehicle_tracks",
     "track_id, frame_id, timestamp_ms, agent_type, x, y, vx, vy, psi_rad, length, width"),
    (re.compile(r"^Veh_smoothed_tracks\.csv$"), "SinD vehicle tracks",
     "track_id, frame_id, timestamp_ms, agent_type, x, y, vx, vy, yaw_rad, length, width"),
)


def undetected_reason(path: str | Path) -> str | None:
    """Why a file (or the first such file of a folder) named as a dataset's tracks file is not
    recognised as one (empty, another delimiter, other columns), or None when ``path`` holds no
    such file. For a clear message where format detection found nothing."""
    p = Path(path)
    try:
        files = [p] if p.is_file() else sorted(p.iterdir()) if p.is_dir() else []
    except OSError:
        return None
    for f in files:
        for pattern, what, needed in _NAMED:
            packed = re.sub(r"\.(gz|zip|bz2|xz)$", "", f.name)
            if packed != f.name and pattern.match(packed) and f.is_file():
                return (f"{display_path(f)}: compressed; the {what} reader reads the published "
                        f"{packed} (decompress it first)")
            if not pattern.match(f.name) or not f.is_file():
                continue
            try:
                with open(f, "rb") as fh:
                    line = fh.readline(1 << 16).decode("utf-8-sig", errors="replace")
            except OSError as exc:
                return f"{display_path(f)}: cannot read ({exc.strerror or exc})"
            line = line.rstrip("\r\n")
            if not line.strip():
                return f"{display_path(f)}: empty file (a {what} file starts with its header)"
            for sep, name in ((";", "semicolons"), ("\t", "tabs")):
                if sep in line and "," not in line:
                    return (f"{display_path(f)}, row 0 (header): the columns are separated by "
                            f"{name}; {what} files are comma-separated (the published format)")
            return (f"{display_path(f)}, row 0 (header): not a {what} header (needs {needed}; "
                    f"found: {line[:200]})")
    return None
