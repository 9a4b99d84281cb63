"""SinD (Xu et al. 2022, a signalised intersection in Tianjin): per recording folder
``Veh_smoothed_tracks.csv``, ``Ped_smoothed_tracks.csv``, ``Veh_tracks_meta.csv``,
``Ped_tracks_meta.csv``, traffic-light CSV(s) ``TrafficLight_*.csv`` and the Lanelet2 map.

Columns (vehicles): ``track_id``, ``frame_id``, ``timestamp_ms``, ``agent_type`` (``car``,
``truck``, ``bus``, ``motorcycle``, ``tricycle``, ``bicycle``), ``x``, ``y`` [m] (local y-up
frame), ``vx``, ``vy`` [m/s], ``yaw_rad`` (the body's orientation, used as the box heading),
``heading_rad`` (direction of motion), ``length``, ``width`` [m], accelerations. Pedestrians:
the same without yaw/heading/size (heading from the velocity, a 0.5 m box), ids may carry a
``P`` prefix and become ``1_000_000 + n``. The clock is ``timestamp_ms`` (tracks at 10 Hz; the
frame rate is taken from the timestamps; frames are ``frame_id`` shifted, when needed, so that
t = frame / fps = ``timestamp_ms`` / 1000 [s] from the recording's zero, not from its first row:
the clock of the traffic-light file's ``timestamp(ms)``). The traffic-light file is a state-change log
(:mod:`citysim_twin.io.signals.state_changes`, "SinD layout").
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.datasets import checks
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    assemble,
    canonical_class,
    concat_parts,
    default_size,
    heading_from_motion,
    ids_from_labels,
    listed,
    read_columns,
    take,
)
from citysim_twin.io.datasets.interaction import interaction_projection

VEH_FILE = "Veh_smoothed_tracks.csv"
PED_FILE = "Ped_smoothed_tracks.csv"
PEDESTRIAN_ID_BASE = 1_000_000
VEHICLE_COLUMNS = {"track_id": "int64", "frame_id": "int64", "timestamp_ms": "float64",
                   "agent_type": "string", "x": "float64", "y": "float64", "vx": "float64",
                   "vy": "float64", "yaw_rad": "float64", "length": "float64", "width": "float64"}
PEDESTRIAN_COLUMNS = {"track_id": "string", "frame_id": "int64", "timestamp_ms": "float64",
                      "agent_type": "string", "x": "float64", "y": "float64", "vx": "float64",
                      "vy": "float64"}


def recording_folders(folder: Path) -> list[Path]:
    """The SinD recording folders (holding ``Veh_smoothed_tracks.csv``) at most three levels
    below ``folder`` (``SinD/Data/<city>/<recording>/``), sorted."""
    found = sorted({p.parent for p in [*folder.glob(f"*/{VEH_FILE}"),
                                       *folder.glob(f"*/*/{VEH_FILE}"),
                                       *folder.glob(f"*/*/*/{VEH_FILE}")]})
    return [p for p in found if not p.name.startswith(".")]


def _recording_folder(path: Path, recording: str | None) -> Path:
    folder = path.parent if path.is_file() else path
    if (folder / VEH_FILE).is_file() and recording is None:
        return folder
    below = recording_folders(folder)
    if recording is not None:
        hit = [p for p in below if p.name == recording]
        if len(hit) == 1:
            return hit[0]
        raise UserInputError(f"{display_path(folder)}: no SinD recording folder {recording!r} "
                             f"(have {', '.join(p.name for p in below[:12]) or 'none'})")
    if len(below) == 1:
        return below[0]
    if below:
        raise UserInputError(f"{display_path(folder)} holds {len(below)} SinD recordings "
                             f"({listed([p.name for p in below], 8)}); give one of them "
                             "(its folder, or --recording NAME)")
    raise UserInputError(f"{display_path(folder)}: no {VEH_FILE} (a SinD recording folder)")


def read_sind(path: Path, *, recording: str | None = None) -> DatasetRecording:
    """One SinD recording folder (or its ``Veh_smoothed_tracks.csv``; a city or ``Data``
    folder holding exactly one recording, or the one named ``recording``)."""
    folder = _recording_folder(Path(path), recording)
    vfile = folder / VEH_FILE
    v = read_columns(vfile, VEHICLE_COLUMNS, what="SinD vehicle tracks")
    checks.check_columns(display_path(vfile), v, positions=("x", "y"),
                         spans={"timestamp_ms": checks.MAX_RECORDING_S * 1000.0})
    vclass = canonical_class(v["agent_type"])
    length, width = default_size(vclass, v["length"], v["width"])
    parts = [{"car_id": v["track_id"], "fid": v["frame_id"], "ts": v["timestamp_ms"],
              "x": v["x"], "y": v["y"], "heading": v["yaw_rad"],
              "speed": np.hypot(v["vx"], v["vy"]), "length": length, "width": width,
              "vclass": vclass}]
    files = [vfile]
    pfile = folder / PED_FILE
    if pfile.is_file():
        p = read_columns(pfile, PEDESTRIAN_COLUMNS, what="SinD pedestrian tracks")
        checks.check_columns(display_path(pfile), p, positions=("x", "y"),
                             spans={"timestamp_ms": checks.MAX_RECORDING_S * 1000.0})
        car = ids_from_labels(p["track_id"], PEDESTRIAN_ID_BASE, display_path(pfile), "track_id")
        order = np.lexsort((p["frame_id"], car))
        p = {k: take(a, order) for k, a in p.items()}
        car = car[order]
        speed = np.hypot(p["vx"], p["vy"])
        heading = np.where(speed > 0.2, np.arctan2(p["vy"], p["vx"]), np.nan)
        heading = np.where(np.isnan(heading), heading_from_motion(car, p["x"], p["y"]), heading)
        pclass = canonical_class(p["agent_type"])
        nan = np.full(len(car), np.nan)
        pl, pw = default_size(pclass, nan, nan)
        parts.append({"car_id": car, "fid": p["frame_id"], "ts": p["timestamp_ms"], "x": p["x"],
                      "y": p["y"], "heading": np.nan_to_num(heading), "speed": speed,
                      "length": pl, "width": pw, "vclass": pclass})
        files.append(pfile)
    cols = concat_parts(parts)
    ts, fid, ids = cols["ts"], cols["fid"], cols["car_id"]
    # the data frames are every 3rd video frame (29.97 Hz): 100.1 ms apart; frame_id is the
    # clock, the frame rate comes from the timestamps (within tracks, in time order)
    ok = (ids[1:] == ids[:-1]) & (np.diff(fid) > 0)
    steps = np.diff(ts)[ok] / np.diff(fid)[ok]
    step_ms = float(np.median(steps)) if len(steps) else 100.0
    if not (step_ms > 0 and math.isfinite(step_ms)):
        raise DataValidationError([Problem(display_path(vfile), "timestamp_ms does not grow "
                                           "with frame_id", column="timestamp_ms")])
    fps = 1000.0 / step_ms
    # frames on the timestamp_ms clock (frame / fps = timestamp_ms / 1000, to within a frame):
    # the traffic-light file's timestamp(ms) is on that clock, so lights and tracks stay in step
    shift = int(np.rint(np.median(ts - fid * step_ms) / step_ms)) if len(ts) else 0
    shift = max(shift, -int(fid.min())) if len(fid) else 0  # no negative frame
    frame = fid + shift
    tracks = assemble(frame=frame, car_id=cols["car_id"], x=cols["x"], y=cols["y"],
                      heading=cols["heading"], speed=cols["speed"], length=cols["length"],
                      width=cols["width"], vclass=cols["vclass"], fps=fps, frame0=0,
                      source=display_path(vfile))
    rec = DatasetRecording("sind", f"sind_{re.sub(r'[^A-Za-z0-9_-]', '_', folder.name)}",
                           tracks, fps, files, len(ts), kind="intersection")
    rec.signal_files = sorted(p for p in folder.glob("*.csv")
                              if "trafficlight" in p.name.lower().replace("_", ""))
    rec.map_file = _map_of(folder, rec.problems)
    rec.map_projection = interaction_projection()
    rec.meta = {"timestamp_step_ms": step_ms, "frame_id_shift": shift}
    return rec


def _map_of(folder: Path, problems: list[str]) -> Path | None:
    """The recording's Lanelet2 map: an ``.osm`` in its folder, else in the city folder above
    (several: the one named after the city, else a ``mapfile*``, else the first, said so)."""
    maps = [p for p in sorted(folder.glob("*.osm")) or sorted(folder.parent.glob("*.osm"))
            if not p.name.startswith("._")]
    if len(maps) <= 1:
        return maps[0] if maps else None
    city = folder.parent.name.lower()
    pick = next((p for p in maps if city and city in p.stem.lower()),
                next((p for p in maps if p.stem.lower().startswith("mapfile")), maps[0]))
    problems.append(f"{len(maps)} maps beside the recording "
                    f"({', '.join(p.name for p in maps)}); read {pick.name}")
    return pick
