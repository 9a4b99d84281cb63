"""SinD (Xu et al. 2022, a signalised intersection in Tianjin): per recording folder
``Veh_smoothed_tracks.csv``, ``Ped_smoothed_tracks.csv``, ``Veh_tracks_meta.csv``,
``Ped_tracks_meta.csv``, traffic-light CSV(s) ``TrafficLight_*.csv`` and the Lanelet2 map.

Columns (vehicles): ``track_id``, ``frame_id``, ``timestamp_ms``, ``agent_type`` (``car``,
``truck``, ``bus``, ``motorcycle``, ``tricycle``, ``bicycle``), ``x``, ``y`` [m] (local y-up
frame), ``vx``, ``vy`` [m/s], ``yaw_rad`` (the body's orientation, used as the box heading),
``heading_rad`` (direction of motion), ``length``, ``width`` [m], accelerations. Pedestrians:
the same without yaw/heading/size (heading from the velocity, a 0.5 m box), ids may carry a
``P`` prefix and become ``1_000_000 + n``. The clock is ``timestamp_ms`` (tracks at 10 Hz; the
frame rate is taken from the timestamps). The traffic-light file is a state-change log
(:mod:`citysim_twin.io.signals.state_changes`, "SinD layout").
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    assemble,
    canonical_class,
    concat_parts,
    default_size,
    heading_from_motion,
    ids_from_labels,
    read_columns,
    take,
)
from citysim_twin.io.datasets.interaction import interaction_projection

VEH_FILE = "Veh_smoothed_tracks.csv"
PED_FILE = "Ped_smoothed_tracks.csv"
PEDESTRIAN_ID_BASE = 1_000_000
VEHICLE_COLUMNS = {"track_id": "int64", "timestamp_ms": "int64", "agent_type": "string",
                   "x": "float64", "y": "float64", "vx": "float64", "vy": "float64",
                   "yaw_rad": "float64", "length": "float64", "width": "float64"}
PEDESTRIAN_COLUMNS = {"track_id": "string", "timestamp_ms": "int64", "agent_type": "string",
                      "x": "float64", "y": "float64", "vx": "float64", "vy": "float64"}


def read_sind(path: Path) -> DatasetRecording:
    """One SinD recording folder (or its ``Veh_smoothed_tracks.csv``)."""
    path = Path(path)
    folder = path.parent if path.is_file() else path
    vfile = folder / VEH_FILE
    if not vfile.is_file():
        raise UserInputError(f"{display_path(folder)}: no {VEH_FILE} (a SinD recording folder)")
    v = read_columns(vfile, VEHICLE_COLUMNS, what="SinD vehicle tracks")
    vclass = canonical_class(v["agent_type"])
    length, width = default_size(vclass, v["length"], v["width"])
    parts = [{"car_id": v["track_id"], "ts": v["timestamp_ms"], "x": v["x"], "y": v["y"],
              "heading": v["yaw_rad"], "speed": np.hypot(v["vx"], v["vy"]), "length": length,
              "width": width, "vclass": vclass}]
    files = [vfile]
    pfile = folder / PED_FILE
    if pfile.is_file():
        p = read_columns(pfile, PEDESTRIAN_COLUMNS, what="SinD pedestrian tracks")
        car = ids_from_labels(p["track_id"], PEDESTRIAN_ID_BASE, display_path(pfile), "track_id")
        order = np.lexsort((p["timestamp_ms"], car))
        p = {k: take(a, order) for k, a in p.items()}
        car = car[order]
        speed = np.hypot(p["vx"], p["vy"])
        heading = np.where(speed > 0.2, np.arctan2(p["vy"], p["vx"]), np.nan)
        heading = np.where(np.isnan(heading), heading_from_motion(car, p["x"], p["y"]), heading)
        pclass = canonical_class(p["agent_type"])
        nan = np.full(len(car), np.nan)
        pl, pw = default_size(pclass, nan, nan)
        parts.append({"car_id": car, "ts": p["timestamp_ms"], "x": p["x"], "y": p["y"],
                      "heading": np.nan_to_num(heading), "speed": speed, "length": pl,
                      "width": pw, "vclass": pclass})
        files.append(pfile)
    cols = concat_parts(parts)
    ts = cols["ts"]
    ids = cols["car_id"]
    steps = np.diff(ts)[(ids[1:] == ids[:-1]) & (np.diff(ts) > 0)] if len(ts) > 1 else ts[:0]
    step_ms = float(np.median(steps)) if len(steps) else 100.0  # within tracks, in time order
    fps = 1000.0 / step_ms
    frame = np.rint((ts - ts.min()) / step_ms).astype(np.int64) if len(ts) else ts
    tracks = assemble(frame=frame, car_id=cols["car_id"], x=cols["x"], y=cols["y"],
                      heading=cols["heading"], speed=cols["speed"], length=cols["length"],
                      width=cols["width"], vclass=cols["vclass"], fps=fps,
                      source=display_path(vfile))
    rec = DatasetRecording("sind", f"sind_{re.sub(r'[^A-Za-z0-9_-]', '_', folder.name)}",
                           tracks, fps, files, len(ts), kind="intersection")
    rec.signal_files = sorted(p for p in folder.glob("*.csv")
                              if "trafficlight" in p.name.lower().replace("_", ""))
    maps = sorted(folder.glob("*.osm")) or sorted(folder.parent.glob("*.osm"))
    rec.map_file = maps[0] if maps else None
    rec.map_projection = interaction_projection()
    rec.meta = {"timestamp_step_ms": step_ms}
    return rec
