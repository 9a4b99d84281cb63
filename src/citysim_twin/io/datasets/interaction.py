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
from citysim_twin.io.datasets import checks
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    LocalGeoref,
    assemble,
    canonical_class,
    concat_parts,
    default_size,
    header_of,
    heading_from_motion,
    ids_from_labels,
    listed,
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


def scenario_kind(name: str) -> str:
    """The site kind a scenario's name tells (``DR_USA_Roundabout_FT`` → roundabout,
    ``DR_CHN_Merging_ZS`` → freeway: merging and lane changing, else intersection)."""
    words = name.lower().split("_")
    if "roundabout" in words:
        return "roundabout"
    return "freeway" if "merging" in words else "intersection"


def scenario_folders(path: Path) -> list[Path]:
    """The scenario folders (holding ``vehicle_tracks_NNN.csv``) of a release root or its
    ``recorded_trackfiles/`` folder, sorted."""
    found = {p.parent for p in [*path.glob("*/vehicle_tracks_*.csv"),
                                *path.glob("recorded_trackfiles/*/vehicle_tracks_*.csv")]}
    return sorted(p for p in found if not p.name.startswith("."))


def _pick(path: Path, recording: str | None) -> tuple[str, Path, list[str]]:
    """(NNN, vehicle file, the other NNN of the folder when none was asked)."""
    if path.is_file():
        m = VEHICLES.match(path.name)
        if not m:
            raise UserInputError(f"{display_path(path)}: not an INTERACTION vehicle_tracks_NNN.csv")
        return m.group(1), path, []
    found = sorted((VEHICLES.match(p.name).group(1), p)  # type: ignore[union-attr]
                   for p in path.glob("vehicle_tracks_*.csv") if VEHICLES.match(p.name))
    if not found:
        scenarios = scenario_folders(path)
        if len(scenarios) == 1:
            return _pick(scenarios[0], recording)
        if scenarios:
            names = listed([p.name for p in scenarios], 8)
            raise UserInputError(f"{display_path(path)} holds {len(scenarios)} INTERACTION "
                                 f"scenarios ({names}); "
                                 "give one scenario folder (recorded_trackfiles/<SCENARIO>)")
        raise UserInputError(f"{display_path(path)}: no vehicle_tracks_NNN.csv here")
    if recording is not None:
        for rid, p in found:
            if rid.isdigit() and str(recording).isdigit() and int(rid) == int(recording):
                return rid, p, []
        raise UserInputError(f"{display_path(path)}: no recording {recording} (have "
                             f"{', '.join(r for r, _ in found[:12])})")
    return found[0][0], found[0][1], [r for r, _ in found[1:]]


CASE_COLUMNS = {"case_id": "float64", "track_id": "string", "timestamp_ms": "float64",
                "agent_type": "string", "x": "float64", "y": "float64", "vx": "float64",
                "vy": "float64"}
CASE_OPTIONAL = {"psi_rad": "float64", "length": "float64", "width": "float64"}
CASE_SUFFIX = re.compile(r"_(train|val|obs|test)$", re.IGNORECASE)


def is_case_file(path: Path) -> bool:
    """A file of the prediction releases (``train/<SCENARIO>_train.csv``, ``val/…_val.csv``,
    ``test_*/…_obs.csv``): the recorded columns after a ``case_id``, vehicles and pedestrians
    together."""
    header = set(header_of(path))
    return path.suffix.lower() == ".csv" and {"case_id", "track_id", "frame_id",
                                              "timestamp_ms", "agent_type", "x", "y"} <= header


def read_interaction(path: Path, *, recording: str | None = None) -> DatasetRecording:
    """One INTERACTION recording (vehicles + pedestrians of the same number), or one case of a
    prediction file (``recording``: its case_id; default the first)."""
    path = Path(path)
    cases = ([path] if path.is_file() and is_case_file(path) else
             [p for p in sorted(path.glob("*.csv")) if is_case_file(p)] if path.is_dir() and
             not any(path.glob("vehicle_tracks_*.csv")) else [])
    if cases:
        return read_case_file(cases[0], case=recording,
                              others=[display_path(p) for p in cases[1:]])
    rid, vfile, others = _pick(path, recording)
    v = read_columns(vfile, VEHICLE_COLUMNS, what="INTERACTION vehicle_tracks")
    checks.check_columns(display_path(vfile), v, positions=("x", "y"),
                         spans={"timestamp_ms": checks.MAX_RECORDING_S * 1000.0})
    files = [vfile]
    parts = [_vehicles(v)]
    pfile = vfile.with_name(f"pedestrian_tracks_{rid}.csv")
    if pfile.is_file():
        p = read_columns(pfile, PEDESTRIAN_COLUMNS, what="INTERACTION pedestrian_tracks")
        checks.check_columns(display_path(pfile), p, positions=("x", "y"),
                             spans={"timestamp_ms": checks.MAX_RECORDING_S * 1000.0})
        parts.append(_pedestrians(p, display_path(pfile)))
        files.append(pfile)
    cols = concat_parts(parts)
    ts = cols.pop("timestamp_ms")
    frame = np.rint(ts / FRAME_MS).astype(np.int64)
    if len(ts) and np.any(np.abs(frame * FRAME_MS - ts) > 1.0):
        bad = int(np.flatnonzero(np.abs(frame * FRAME_MS - ts) > 1.0)[0])
        n_v = len(v["track_id"])  # vehicle rows first, in file order (pedestrians re-sorted)
        raise DataValidationError([Problem(display_path(vfile if bad < n_v else files[-1]),
                                           f"timestamp_ms {int(ts[bad])} is not on the 100 ms "
                                           "(10 Hz) clock", row=bad + 1 if bad < n_v else None,
                                           column="timestamp_ms")])
    tracks = assemble(frame=frame, car_id=cols["car_id"], x=cols["x"], y=cols["y"],
                      heading=cols["heading"], speed=cols["speed"], length=cols["length"],
                      width=cols["width"], vclass=cols["vclass"], fps=1000.0 / FRAME_MS,
                      source=display_path(vfile))
    scenario_name = vfile.parent.name
    rec = DatasetRecording("interaction", f"interaction_{scenario_name}_{rid}", tracks,
                           1000.0 / FRAME_MS, files, len(frame), kind=scenario_kind(scenario_name))
    rec.map_file = find_interaction_map(vfile.parent)
    rec.map_projection = interaction_projection()
    rec.meta = {"scenario": scenario_name, "recording": rid}
    if others:
        rec.problems.append(f"{display_path(vfile.parent)}: {len(others) + 1} recordings ({rid}, "
                            f"{listed(others, 5)}); read "
                            f"{rid} (--recording NNN, or give vehicle_tracks_NNN.csv, for another)")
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
    heading = walking_heading(car, p["x"], p["y"], p["vx"], p["vy"])
    nan = np.full(len(car), np.nan)
    length, width = default_size(vclass, nan, nan)
    return {"car_id": car, "timestamp_ms": p["timestamp_ms"], "x": p["x"], "y": p["y"],
            "heading": heading, "speed": speed, "length": length, "width": width,
            "vclass": vclass}


def walking_heading(car: np.ndarray, x: np.ndarray, y: np.ndarray, vx: np.ndarray,
                    vy: np.ndarray) -> np.ndarray:
    """Heading [rad] of road users the dataset gives none (rows grouped by user, in time
    order): the velocity's direction above 0.2 m/s, else the motion's, else 0."""
    heading = np.where(np.hypot(vx, vy) > 0.2, np.arctan2(vy, vx), np.nan)
    heading = np.where(np.isnan(heading), heading_from_motion(car, x, y), heading)
    return np.where(np.isnan(heading), 0.0, heading)


def _case_ids(labels, source: str) -> np.ndarray:
    """Vehicle ids as written, pedestrian labels ``P<n>`` → ``1_000_000 + n``."""
    cats = [str(v) for v in labels.categories]
    lookup = []
    for i, v in enumerate(cats):
        digits = re.sub(r"\D", "", v)
        if not digits:
            row = int(np.flatnonzero(np.asarray(labels.codes) == i)[0]) + 1
            raise DataValidationError([Problem(source, f"track_id {v!r} has no number", row=row,
                                               column="track_id")])
        lookup.append(int(digits) + (0 if v.strip().isdigit() else PEDESTRIAN_ID_BASE))
    return np.array(lookup + [-1], np.int64)[np.asarray(labels.codes, np.int64)]


def read_case_file(path: Path, *, case: str | None = None, others: list[str] | None = None
                   ) -> DatasetRecording:
    """One case (a 4 s scene, 10 Hz) of an INTERACTION prediction file: its vehicles (given
    ``psi_rad``, ``length``, ``width``) and pedestrians/bicycles (those empty: heading from the
    motion, a :data:`~.common.PEDESTRIAN_SIZE_M` box)."""
    source = display_path(path)
    c = read_columns(path, CASE_COLUMNS, optional=CASE_OPTIONAL, what="INTERACTION case file")
    ids = np.unique(c["case_id"][np.isfinite(c["case_id"])])
    if not len(ids):
        raise DataValidationError([Problem(source, "no case_id", column="case_id")])
    want = float(case) if case is not None else float(ids[0])
    if want not in ids:
        raise UserInputError(f"{source}: no case {case} (cases {ids[0]:g}…{ids[-1]:g})")
    keep = c["case_id"] == want
    c = {k: take(a, np.flatnonzero(keep)) for k, a in c.items()}
    car = _case_ids(c["track_id"], source)
    ts = c["timestamp_ms"]
    order = np.lexsort((ts, car))
    c = {k: take(a, order) for k, a in c.items()}
    car, ts = car[order], ts[order]
    vclass = canonical_class(c["agent_type"])
    nan = np.full(len(car), np.nan)
    psi = c.get("psi_rad", nan)
    heading = np.where(np.isfinite(psi), psi,
                       walking_heading(car, c["x"], c["y"], c["vx"], c["vy"]))
    length, width = default_size(vclass, c.get("length", nan), c.get("width", nan))
    frame = np.rint(ts / FRAME_MS).astype(np.int64)
    tracks = assemble(frame=frame, car_id=car, x=c["x"], y=c["y"], heading=heading,
                      speed=np.hypot(c["vx"], c["vy"]), length=length, width=width,
                      vclass=vclass, fps=1000.0 / FRAME_MS, source=source)
    scenario = CASE_SUFFIX.sub("", path.stem)
    rec = DatasetRecording("interaction", f"interaction_{scenario}_case{want:g}", tracks,
                           1000.0 / FRAME_MS, [path], len(car), kind=scenario_kind(scenario))
    if len(ids) > 1:
        rec.problems.append(f"{source}: {len(ids)} cases (separate 4 s scenes); read case "
                            f"{want:g} (give the case as the recording to read another)")
    if others:
        rec.problems.append(f"{len(others) + 1} case files in the folder; read {source}")
    rec.map_file = next((m for m in (path.parent.parent / "maps" / f"{scenario}.osm",
                                     path.parent / "maps" / f"{scenario}.osm",
                                     path.parent / f"{scenario}.osm") if m.is_file()), None)
    rec.map_projection = interaction_projection()
    rec.meta = {"scenario": scenario, "case": want, "cases": len(ids)}
    return rec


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
