"""INTERACTION (Zhan et al. 2019): ``vehicle_tracks_NNN.csv`` and ``pedestrian_tracks_NNN.csv``
per recording, with the scenario's Lanelet2 map ``maps/<SCENARIO>.osm``.

Columns: ``track_id``, ``frame_id``, ``timestamp_ms`` (10 Hz: 100 ms steps), ``agent_type``,
``x``, ``y`` [m] box centre in the map's local frame (y up), ``vx``, ``vy`` [m/s], and for
vehicles ``psi_rad`` (heading, counter-clockwise from +x), ``length``, ``width`` [m].
Pedestrian files have no heading nor size (ids like ``P1``): heading from the velocity (from the
motion when standing), a :data:`~.common.PEDESTRIAN_SIZE_M` box; ``agent_type``
``pedestrian/bicycle`` is kept as ``pedestrian``. Pedestrian ids become ``1_000_000 + n``.
The map's nodes are WGS84 projected by Lanelet2's UTM projector with origin (0, 0) (UTM zone 31N,
origin offset subtracted) — see :mod:`.lanelet2`.
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    LocalGeoref,
    assemble,
    canonical_class,
    concat_parts,
    default_size,
    heading_from_motion,
    ids_from_labels,
    read_columns,
    take,
)

VEHICLES = re.compile(r"^vehicle_tracks_(\d+)\.csv$")
PEDESTRIAN_ID_BASE = 1_000_000
FRAME_MS = 100.0
VEHICLE_COLUMNS = {"track_id": "int64", "timestamp_ms": "int64", "agent_type": "string",
                   "x": "float64", "y": "float64", "vx": "float64", "vy": "float64",
                   "psi_rad": "float64", "length": "float64", "width": "float64"}
PEDESTRIAN_COLUMNS = {"track_id": "string", "timestamp_ms": "int64", "agent_type": "string",
                      "x": "float64", "y": "float64", "vx": "float64", "vy": "float64"}


def interaction_projection() -> LocalGeoref:
    """Lanelet2's ``UtmProjector(Origin(0, 0))``: local = UTM 31N − UTM(0°, 0°)."""
    return LocalGeoref("EPSG:32631", (166021.44308054162, 0.0),
                       source="Lanelet2 UTM projector, origin (0, 0)")


def _pick(path: Path, recording: str | None) -> tuple[str, Path]:
    if path.is_file():
        m = VEHICLES.match(path.name)
        if not m:
            raise UserInputError(f"{display_path(path)}: not an INTERACTION vehicle_tracks_NNN.csv")
        return m.group(1), path
    found = sorted((VEHICLES.match(p.name).group(1), p)  # type: ignore[union-attr]
                   for p in path.glob("vehicle_tracks_*.csv") if VEHICLES.match(p.name))
    if not found:
        raise UserInputError(f"{display_path(path)}: no vehicle_tracks_NNN.csv here")
    if recording is not None:
        for rid, p in found:
            if int(rid) == int(recording):
                return rid, p
        raise UserInputError(f"{display_path(path)}: no recording {recording}")
    return found[0]


def read_interaction(path: Path, *, recording: str | None = None) -> DatasetRecording:
    """One INTERACTION recording (vehicles + pedestrians of the same number)."""
    rid, vfile = _pick(Path(path), recording)
    v = read_columns(vfile, VEHICLE_COLUMNS, what="INTERACTION vehicle_tracks")
    files = [vfile]
    parts = [_vehicles(v)]
    pfile = vfile.with_name(f"pedestrian_tracks_{rid}.csv")
    if pfile.is_file():
        p = read_columns(pfile, PEDESTRIAN_COLUMNS, what="INTERACTION pedestrian_tracks")
        parts.append(_pedestrians(p, display_path(pfile)))
        files.append(pfile)
    cols = concat_parts(parts)
    ts = cols.pop("timestamp_ms")
    frame = np.rint(ts / FRAME_MS).astype(np.int64)
    if len(ts) and np.any(np.abs(frame * FRAME_MS - ts) > 1.0):
        bad = int(np.flatnonzero(np.abs(frame * FRAME_MS - ts) > 1.0)[0])
        raise DataValidationError([Problem(display_path(vfile), f"timestamp_ms {int(ts[bad])} is "
                                           "not on the 100 ms (10 Hz) clock",
                                           column="timestamp_ms")])
    tracks = assemble(frame=frame, car_id=cols["car_id"], x=cols["x"], y=cols["y"],
                      heading=cols["heading"], speed=cols["speed"], length=cols["length"],
                      width=cols["width"], vclass=cols["vclass"], fps=1000.0 / FRAME_MS,
                      source=display_path(vfile))
    scenario_name = vfile.parent.name
    rec = DatasetRecording("interaction", f"interaction_{scenario_name}_{rid}", tracks,
                           1000.0 / FRAME_MS, files, len(frame), kind="intersection")
    rec.map_file = find_interaction_map(vfile.parent)
    rec.map_projection = interaction_projection()
    rec.meta = {"scenario": scenario_name, "recording": rid}
    return rec


def _vehicles(v: dict) -> dict[str, np.ndarray]:
    vclass = canonical_class(v["agent_type"])
    length, width = default_size(vclass, v["length"], v["width"])
    return {"car_id": v["track_id"], "timestamp_ms": v["timestamp_ms"], "x": v["x"], "y": v["y"],
            "heading": v["psi_rad"], "speed": np.hypot(v["vx"], v["vy"]), "length": length,
            "width": width, "vclass": vclass}


def _pedestrians(p: dict, source: str) -> dict[str, np.ndarray]:
    car = ids_from_labels(p["track_id"], PEDESTRIAN_ID_BASE, source, "track_id")
    order = np.lexsort((p["timestamp_ms"], car))
    p = {k: take(a, order) for k, a in p.items()}
    car = car[order]
    vclass = canonical_class(p["agent_type"])
    speed = np.hypot(p["vx"], p["vy"])
    heading = np.where(speed > 0.2, np.arctan2(p["vy"], p["vx"]), np.nan)
    motion = heading_from_motion(car, p["x"], p["y"])
    heading = np.where(np.isnan(heading), motion, heading)
    heading = np.where(np.isnan(heading), 0.0, heading)
    nan = np.full(len(car), np.nan)
    length, width = default_size(vclass, nan, nan)
    return {"car_id": car, "timestamp_ms": p["timestamp_ms"], "x": p["x"], "y": p["y"],
            "heading": heading, "speed": speed, "length": length, "width": width,
            "vclass": vclass}


def find_interaction_map(track_folder: Path) -> Path | None:
    """``maps/<SCENARIO>.osm`` of a ``recorded_trackfiles/<SCENARIO>/`` folder (also an
    ``.osm`` inside the folder itself)."""
    name = track_folder.name
    for cand in (track_folder / f"{name}.osm", track_folder.parent.parent / "maps" / f"{name}.osm",
                 track_folder.parent / "maps" / f"{name}.osm"):
        if cand.is_file():
            return cand
    inside = sorted(track_folder.glob("*.osm"))
    return inside[0] if len(inside) == 1 else None
