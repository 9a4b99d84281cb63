"""The canonical track table: one schema for observed and simulated vehicles.

Every reader and every simulator output ends here, so one analysis code serves both.

Columns (SI units, site frame — see :mod:`citysim_twin.geo`):

==========  ========  =====================================================================
t           float64   time [s] since the start of the segment (frame / fps)
frame       int32     frame index of the segment's clock
segment     int16     index of the source file/segment (0 for a single file or a simulation)
track_id    int64     track id, unique within the table (``piece·10¹² + segment·10⁷ + car_id``)
car_id      int64     vehicle id as in the source (unique within a segment)
x, y        float64   box centre [m], right-handed site frame
heading     float64   [rad], 0 = +x, counter-clockwise, in (−π, π]
speed       float64   [m/s]
length      float32   [m], per-track median of |P1−P2|
width       float32   [m], per-track median of |P1−P4|
lane_id     int32     lane polygon index (CitySim laneId), −1 outside every polygon
c1x … c4y   float64   optional box corners [m]: 1 front-right, 2 rear-right, 3 rear-left, 4 front-left
==========  ========  =====================================================================

A vehicle the reader cut at a gap a straight line would not bridge
(:mod:`citysim_twin.io.citysim.gaps`) is several *pieces*: tracks of the same ``segment`` and
``car_id`` whose ``track_id`` adds ``piece·``:data:`PIECE_STRIDE` (piece 0 is the vehicle's
first). Anything pairing vehicles (conflicts, leaders) or matching them (ground truth) uses
:func:`vehicle_of`, never the track id alone.

Rows are sorted by (segment, track_id, frame). ``df.attrs`` carries provenance: ``site``,
``source``, ``synthetic`` (bool), ``fps``, ``frame`` (= "site").
"""

from __future__ import annotations

import numpy as np
import pandas as pd

SCHEMA_VERSION = 1

BASE_COLUMNS: dict[str, str] = {
    "t": "float64",
    "frame": "int32",
    "segment": "int16",
    "track_id": "int64",
    "car_id": "int64",
    "x": "float64",
    "y": "float64",
    "heading": "float64",
    "speed": "float64",
    "length": "float32",
    "width": "float32",
    "lane_id": "int32",
}
CORNER_COLUMNS: list[str] = [f"c{i}{a}" for i in range(1, 5) for a in "xy"]
TRACK_ID_STRIDE = 10**7
"""``track_id = piece * PIECE_STRIDE + segment * TRACK_ID_STRIDE + car_id``"""
PIECE_STRIDE = 10**12
"""``track_id`` step of each further piece of a vehicle cut at a gap (above every segment's id
block: segments < 10⁵)."""


def make_track_id(segment: np.ndarray | int, car_id: np.ndarray | int,
                  piece: np.ndarray | int = 0) -> np.ndarray:
    """Table-unique track id from the segment index, the source vehicle id and the piece."""
    return (np.asarray(piece, dtype=np.int64) * PIECE_STRIDE
            + np.asarray(segment, dtype=np.int64) * TRACK_ID_STRIDE + np.asarray(car_id, np.int64))


def vehicle_of(track_id: np.ndarray | int) -> np.ndarray:
    """The vehicle of track ids (``segment·10⁷ + car_id``, the same for all its pieces)."""
    return np.asarray(track_id, dtype=np.int64) % PIECE_STRIDE


def segment_of(track_id: np.ndarray | int) -> np.ndarray:
    """The segment index of track ids (pieces included)."""
    return vehicle_of(track_id) // TRACK_ID_STRIDE


def piece_of(track_id: np.ndarray | int) -> np.ndarray:
    """The piece index of track ids (0: a vehicle's first or only track)."""
    return np.asarray(track_id, dtype=np.int64) // PIECE_STRIDE


def same_vehicle(a: np.ndarray | int, b: np.ndarray | int) -> np.ndarray:
    """Whether track ids ``a`` and ``b`` are pieces of one vehicle (itself included)."""
    return vehicle_of(a) == vehicle_of(b)


def _copy_on_write() -> bool:
    """True when pandas' Copy-on-Write protects a shallow copy's caller (always in pandas ≥ 3)."""
    if int(pd.__version__.split(".")[0]) >= 3:
        return True
    return bool(pd.options.mode.copy_on_write)


VEHICLE_CLASSES: tuple[str, ...] = ("car", "suv", "truck", "bus")
"""The canonical vehicle classes (``vclass`` column); also the vType ids of calibrated and
synthetic vehicles."""
SUMO_VCLASS: dict[str, str] = {"car": "passenger", "suv": "passenger", "truck": "truck", "bus": "bus"}
"""SUMO ``vClass`` of each canonical vehicle class."""

# Length classes used only when a recording carries no vehicle class (real CitySim data):
# an approximation by box length [m]; synthetic recordings carry the true class. The names are
# the vType ids of calibrated and synthetic vehicles.
LENGTH_CLASSES: tuple[tuple[float, str], ...] = ((4.85, "car"), (6.5, "suv"), (11.0, "truck"))
LONGEST_CLASS = "bus"


def class_from_length(length_m: np.ndarray) -> np.ndarray:
    """Approximate vehicle class (car/suv/truck/bus) from box length [m]."""
    length_m = np.asarray(length_m, float)
    out = np.full(length_m.shape, LONGEST_CLASS, dtype=object)
    for upper, name in reversed(LENGTH_CLASSES):
        out[length_m < upper] = name
    return out


def has_corners(df: pd.DataFrame) -> bool:
    """True when the table carries the four box corners."""
    return all(c in df.columns for c in CORNER_COLUMNS)


def conform(df: pd.DataFrame, *, sort: bool = True) -> pd.DataFrame:
    """Return ``df`` with canonical dtypes and column order (extra columns kept at the end).

    Missing ``segment``/``car_id``/``track_id`` are derived; other missing base columns raise
    ``ValueError`` naming them.
    """
    df = df.copy(deep=not _copy_on_write())  # with CoW a shallow copy is safe and free
    if "segment" not in df:
        df["segment"] = 0
    if "car_id" not in df and "track_id" in df:
        df["car_id"] = np.asarray(df["track_id"], np.int64) % TRACK_ID_STRIDE
    if "track_id" not in df and "car_id" in df:
        df["track_id"] = make_track_id(df["segment"].to_numpy(), df["car_id"].to_numpy())
    if "lane_id" not in df:
        df["lane_id"] = -1
    missing = [c for c in BASE_COLUMNS if c not in df.columns]
    if missing:
        raise ValueError(f"canonical track table lacks column(s): {', '.join(missing)}")
    for col, dtype in BASE_COLUMNS.items():
        if df[col].dtype != dtype:
            df[col] = df[col].astype(dtype)
    order = list(BASE_COLUMNS)
    order += [c for c in CORNER_COLUMNS if c in df.columns]
    order += [c for c in df.columns if c not in order]
    df = df[order]
    if sort:
        df = df.sort_values(["segment", "track_id", "frame"], kind="stable").reset_index(drop=True)
    return df


def box_corners(df: pd.DataFrame) -> np.ndarray:
    """Box corners [m] as an (n, 4, 2) array in the official order (FR, RR, RL, FL).

    Uses the corner columns when present, else builds them from centre, heading, length, width.
    """
    if has_corners(df):
        return df[CORNER_COLUMNS].to_numpy(np.float64).reshape(-1, 4, 2)
    return corners_from_pose(
        df["x"].to_numpy(), df["y"].to_numpy(), df["heading"].to_numpy(),
        df["length"].to_numpy(np.float64), df["width"].to_numpy(np.float64),
    )


def corners_from_pose(
    x: np.ndarray, y: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray
) -> np.ndarray:
    """(n, 4, 2) corners [m] (FR, RR, RL, FL) of boxes centred at x, y with heading [rad]."""
    c, s = np.cos(heading), np.sin(heading)
    hl, hw = np.asarray(length) / 2.0, np.asarray(width) / 2.0
    fx, fy = c * hl, s * hl  # forward half-length vector
    rx, ry = s * hw, -c * hw  # rightward half-width vector (right of heading in a y-up frame)
    out = np.empty((len(np.atleast_1d(x)), 4, 2))
    out[:, 0, 0], out[:, 0, 1] = x + fx + rx, y + fy + ry
    out[:, 1, 0], out[:, 1, 1] = x - fx + rx, y - fy + ry
    out[:, 2, 0], out[:, 2, 1] = x - fx - rx, y - fy - ry
    out[:, 3, 0], out[:, 3, 1] = x + fx - rx, y + fy - ry
    return out


def front_from_centre(x, y, heading, length) -> tuple[np.ndarray, np.ndarray]:
    """Front-bumper centre [m] of boxes centred at (x, y) with heading [rad] (any metric frame).

    SUMO positions a vehicle by its front bumper; the drone data give the box centre."""
    half = np.asarray(length, float) / 2.0
    return np.asarray(x) + half * np.cos(heading), np.asarray(y) + half * np.sin(heading)


def centre_from_front(x, y, heading, length) -> tuple[np.ndarray, np.ndarray]:
    """Box centre [m] from the front-bumper centre (inverse of :func:`front_from_centre`)."""
    half = np.asarray(length, float) / 2.0
    return np.asarray(x) - half * np.cos(heading), np.asarray(y) - half * np.sin(heading)


def iter_segments(df: pd.DataFrame):
    """Yield ``(segment, sub_table)`` — analyses that pair vehicles work within one segment."""
    for seg, sub in df.groupby("segment", sort=True):
        yield int(seg), sub


def summary(df: pd.DataFrame) -> dict:
    """Counts for reports: rows, vehicles, segments, frames, duration [s]."""
    if df.empty:
        return {"rows": 0, "vehicles": 0, "segments": 0, "frames": 0, "duration_s": 0.0}
    dur = df.groupby("segment")["t"].agg(lambda s: s.max() - s.min()).sum()
    return {
        "rows": int(len(df)),
        "vehicles": int(df["track_id"].nunique()),
        "segments": int(df["segment"].nunique()),
        "frames": int(df.groupby("segment")["frame"].nunique().sum()),
        "duration_s": float(dur),
    }
