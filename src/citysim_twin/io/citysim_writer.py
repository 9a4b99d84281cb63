"""CitySim trajectory CSV writer: canonical tracks → the 48 official columns, byte-deterministic.

Pure numpy/pandas/pyarrow (no SUMO). Each row is one vehicle in one frame, written exactly as
CitySim does: pixel, feet (= pixel × ft_per_px) and WGS84 for the box centre, head (front
centre), tail (rear centre) and the corners 1 front-right, 2 rear-right, 3 rear-left,
4 front-left; ``speed`` [mph]; ``heading`` = compass bearing (true north, clockwise) [deg];
``course`` = angle from image +X towards image +Y (clockwise on screen) in [0, 360) [deg];
``laneId`` by the official polygon rule on the *written* centre pixel (so a reader re-applying
the rule to the file agrees on every row). Rows are sorted by (frameNum, carId).
"""

from __future__ import annotations

import gzip
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from citysim_twin.fileio import atomic_write_bytes
from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import lane_id_at
from citysim_twin.io.schema import CITYSIM_COLUMNS, POINTS
from citysim_twin.tracks import box_corners
from citysim_twin.units import MS_TO_MPH

DECIMALS = {"px": 3, "ft": 4, "deg": 8, "speed": 3, "angle": 3}
"""Written precision: pixel 1e-3 px, feet 1e-4 ft, lat/lon 1e-8 deg (≈1 mm), mph, degrees."""


def citysim_table(
    tracks: pd.DataFrame,
    georef: Georeference,
    polygons: list[np.ndarray] | None,
    *,
    with_latlon: bool = True,
) -> pd.DataFrame:
    """The CitySim rows of canonical ``tracks`` (site frame; corners used when present).

    ``tracks`` needs ``frame, car_id, x, y, heading, speed`` and either the corner columns or
    ``length, width``. ``polygons`` = the site's lane polygons (None → laneId −1 everywhere).
    """
    return pd.DataFrame(citysim_columns(tracks, georef, polygons, with_latlon=with_latlon))


def lane_ids_as_written(
    x: np.ndarray, y: np.ndarray, georef: Georeference, polygons: list[np.ndarray] | None
) -> np.ndarray:
    """laneId the writer gives box centres at site x, y [m]: the rule on the rounded pixel."""
    X, Y = georef.site_to_px(x, y)
    if not polygons:
        return np.full(len(X), -1, np.int32)
    return lane_id_at(polygons, np.round(X, DECIMALS["px"]), np.round(Y, DECIMALS["px"]))


def citysim_columns(
    tracks: pd.DataFrame,
    georef: Georeference,
    polygons: list[np.ndarray] | None,
    *,
    with_latlon: bool = True,
) -> dict[str, np.ndarray]:
    """:func:`citysim_table` as a dict of columns (in file order), without a DataFrame."""
    order = np.lexsort((tracks["car_id"].to_numpy(), tracks["frame"].to_numpy()))
    df = tracks.iloc[order]
    n = len(df)
    corners = box_corners(df)  # (n, 4, 2) site metres: FR, RR, RL, FL
    pts = np.empty((n, 7, 2))
    pts[:, 0, 0] = df["x"].to_numpy(np.float64)
    pts[:, 0, 1] = df["y"].to_numpy(np.float64)
    pts[:, 1] = 0.5 * (corners[:, 0] + corners[:, 3])  # head: front-right/front-left midpoint
    pts[:, 2] = 0.5 * (corners[:, 1] + corners[:, 2])  # tail
    pts[:, 3:7] = corners
    xs, ys = pts[..., 0], pts[..., 1]
    Xft, Yft = georef.site_to_ft(xs, ys)
    X, Y = georef.ft_to_px(Xft, Yft)
    X, Y = np.round(X, DECIMALS["px"]), np.round(Y, DECIMALS["px"])
    Xft, Yft = np.round(Xft, DECIMALS["ft"]), np.round(Yft, DECIMALS["ft"])
    cols: dict[str, np.ndarray] = {
        "frameNum": df["frame"].to_numpy(np.int64),
        "carId": df["car_id"].to_numpy(np.int64),
    }
    for i, p in enumerate(POINTS):
        cols[f"{p}X"], cols[f"{p}Y"] = X[:, i], Y[:, i]
    for i, p in enumerate(POINTS):
        cols[f"{p}Xft"], cols[f"{p}Yft"] = Xft[:, i], Yft[:, i]
    if with_latlon:
        lon, lat = georef.site_to_wgs84(xs, ys)
        lon, lat = np.round(lon, DECIMALS["deg"]), np.round(lat, DECIMALS["deg"])
        for i, p in enumerate(POINTS):
            cols[f"{p}Lat"], cols[f"{p}Lon"] = lat[:, i], lon[:, i]
    heading = df["heading"].to_numpy(np.float64)
    cols["speed"] = np.round(df["speed"].to_numpy(np.float64) * MS_TO_MPH, DECIMALS["speed"])
    cols["heading"] = _angle_0_360(georef.site_heading_to_bearing(heading))
    cols["course"] = _angle_0_360(-np.degrees(heading))
    if polygons:
        cols["laneId"] = lane_id_at(polygons, cols["carCenterX"], cols["carCenterY"])
    else:
        cols["laneId"] = np.full(n, -1, np.int32)
    return {c: cols[c] for c in CITYSIM_COLUMNS if c in cols}


def _angle_0_360(deg: np.ndarray) -> np.ndarray:
    """Round to the written precision and wrap into [0, 360)."""
    a = np.round(np.mod(deg, 360.0), DECIMALS["angle"])
    a[a >= 360.0] -= 360.0
    return a


def citysim_csv_bytes(table: pd.DataFrame | dict[str, np.ndarray]) -> bytes:
    """CSV text of a CitySim table or column dict (header, no index, no quoting), deterministic."""
    if isinstance(table, pd.DataFrame):
        arrow = pa.Table.from_pandas(table, preserve_index=False)
    else:
        arrow = pa.table(table)
    buf = io.BytesIO()
    buf.write((",".join(arrow.column_names) + "\n").encode("ascii"))
    if arrow.num_rows:
        pacsv.write_csv(arrow, buf, pacsv.WriteOptions(include_header=False, quoting_style="none"))
    return buf.getvalue()


def write_citysim_csv(
    path: str | Path, table: pd.DataFrame | dict[str, np.ndarray], *, compresslevel: int = 6
) -> Path:
    """Write a CitySim table atomically; ``.csv.gz`` is gzip with a fixed header (mtime 0)."""
    path = Path(path)
    data = citysim_csv_bytes(table)
    if path.name.endswith(".gz"):
        out = io.BytesIO()
        with gzip.GzipFile(filename="", mode="wb", fileobj=out, compresslevel=compresslevel,
                           mtime=0) as gz:
            gz.write(data)
        data = out.getvalue()
    return atomic_write_bytes(path, data)


def write_citysim_folder(folder: str | Path, tracks: pd.DataFrame, georef: Georeference,
                         polygons: list[np.ndarray] | None, name: str, *,
                         with_latlon: bool = True) -> list[Path]:
    """Canonical ``tracks`` as a CitySim folder: ``<folder>/Trajectories/<name>-NN.csv``, one
    file per segment (NN = segment + 1), each in the official 48 columns; returns the files.

    The recording's own clock is kept (``frameNum`` = its frame index); the frame rate goes
    into the site's scenario (``[frame] fps``), as CitySim tools read it from there."""
    traj = Path(folder) / "Trajectories"
    traj.mkdir(parents=True, exist_ok=True)
    out = []
    for seg, sub in tracks.groupby("segment", sort=True):
        path = traj / f"{name}-{int(seg) + 1:02d}.csv"
        out.append(write_citysim_csv(path, citysim_columns(sub, georef, polygons,
                                                             with_latlon=with_latlon)))
    return out
