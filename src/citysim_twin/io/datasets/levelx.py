"""The levelX family (highD, inD, rounD, exiD, uniD; fka / ika RWTH Aachen): ``NN_tracks.csv``,
``NN_tracksMeta.csv``, ``NN_recordingMeta.csv`` per recording, in the release's ``data/`` folder
(the first recording, or ``recording``; the others are named in the problems).

**highD** (25 Hz, German motorways): ``x``, ``y`` [m] are the **upper-left corner** of the
vehicle's axis-aligned box in an image-like frame (**y down**); ``width`` is the box extent along
x (the vehicle's length), ``height`` along y (its width); ``xVelocity``/``yVelocity`` [m/s] in the
same y-down frame; ``drivingDirection`` 1 = upper lanes driving towards −x, 2 = lower lanes
towards +x; the lane markings' y [m] are ``upperLaneMarkings``/``lowerLaneMarkings``
(``;``-separated) in the recording meta. No georeference is published. Read into a y-up local
frame: centre ``(x + width/2, −(y + height/2))``, heading ``atan2(−yVelocity, xVelocity)``.

**inD / rounD / exiD / uniD** (25 Hz): ``xCenter``, ``yCenter`` [m] the box centre in a local y-up frame
whose origin is the UTM point ``(xUtmOrigin, yUtmOrigin)`` of the recording meta (UTM zone of
``lonLocation``, 32N for Germany); ``heading`` [deg] counter-clockwise from +x; ``width``,
``length`` [m] (0 for VRUs → :data:`~.common.PEDESTRIAN_SIZE_M`); ``class`` in the tracks meta
(``car``, ``truck_bus``, ``van``, ``truck``, ``trailer``, ``bus``, ``motorcycle``, ``bicycle``,
``pedestrian``). ``orthoPxToMeter`` is the background image's scale (reported, not needed).
"""

from __future__ import annotations

import logging
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io.datasets import checks
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    LaneStrip,
    LocalGeoref,
    assemble,
    canonical_class,
    default_size,
    header_of,
    listed,
    per_row,
    read_columns,
)

log = logging.getLogger(__name__)

TRACKS = re.compile(r"^(\d+)_tracks\.csv$")
HIGHD_COLUMNS = {"frame": "int64", "id": "int64", "x": "float64", "y": "float64",
                 "width": "float64", "height": "float64", "xVelocity": "float64",
                 "yVelocity": "float64"}
XCENTER_COLUMNS = {"trackId": "int64", "frame": "int64", "xCenter": "float64",
                   "yCenter": "float64", "heading": "float64", "width": "float64",
                   "length": "float64", "xVelocity": "float64", "yVelocity": "float64"}
VARIANTS = ("highd", "ind", "round", "exid", "unid")


def recordings_in(folder: Path) -> list[tuple[str, Path]]:
    """(recording id, tracks file) of every ``NN_tracks.csv`` in ``folder`` (sorted)."""
    out = []
    for p in sorted(folder.glob("*_tracks.csv")):
        m = TRACKS.match(p.name)
        if m and not p.name.startswith("._"):
            out.append((m.group(1), p))
    return out


def variant_of(tracks_file: Path) -> str | None:
    """``highd`` / ``ind`` / ``round`` / ``exid`` from the tracks header and the folder names."""
    header = set(header_of(tracks_file))
    if {"x", "y", "width", "height", "id", "frame"} <= header and "xCenter" not in header:
        return "highd"
    if not {"xCenter", "yCenter", "heading", "trackId"} <= header:
        return None
    if {"laneletId", "latLaneCenterOffset"} & header:
        return "exid"
    names = [p.name.lower() for p in [tracks_file.parent, tracks_file.parent.parent]]
    for variant in ("unid", "round", "exid", "ind"):  # the release folders: uniD-dataset-v1.0/…
        if any(n.startswith(variant) for n in names):
            return variant
    classes = _meta_classes(tracks_file)
    if "truck_bus" in classes:
        return "ind"
    if classes & {"van", "trailer"}:
        return "round"
    return "ind"


def _meta_classes(tracks_file: Path) -> set[str]:
    """The class names of the recording's tracks meta (empty when unreadable)."""
    m = TRACKS.match(tracks_file.name)
    meta = tracks_file.with_name(f"{m.group(1)}_tracksMeta.csv") if m else None
    if meta is None or not meta.is_file():
        return set()
    header = header_of(meta)
    if "class" not in header:
        return set()
    k = header.index("class")
    out = set()
    with open(meta, encoding="utf-8", errors="replace") as fh:
        next(fh, None)
        for line in fh:
            cells = line.rstrip("\r\n").split(",")
            if len(cells) > k:
                out.add(cells[k].strip().strip('"').lower())
    return out


def _meta_value(meta: dict[str, np.ndarray], key: str, default=None):
    values = meta.get(key)
    if values is None or len(values) == 0:
        return default
    return values[0]


def _pick(path: Path, recording: str | None) -> tuple[str, Path, list[str]]:
    """(recording id, tracks file, the other recordings of the folder when none was asked)."""
    if path.is_file():
        m = TRACKS.match(path.name)
        if not m:
            raise UserInputError(f"{display_path(path)}: not a levelX NN_tracks.csv file")
        return m.group(1), path, []
    found = recordings_in(path)
    if not found and recordings_in(path / "data"):  # the release's root: <name>-dataset-v1.0/
        path = path / "data"
        found = recordings_in(path)
    if not found:
        raise UserInputError(f"{display_path(path)}: no NN_tracks.csv (levelX recording) here")
    if recording is not None:
        for rid, p in found:
            if rid.isdigit() and str(recording).isdigit() and int(rid) == int(recording):
                return rid, p, []
        raise UserInputError(f"{display_path(path)}: no recording {recording} (have "
                             f"{', '.join(r for r, _ in found)})")
    return found[0][0], found[0][1], [r for r, _ in found[1:]]


def read_levelx(path: Path, *, recording: str | None = None, variant: str | None = None
                ) -> DatasetRecording:
    """One levelX recording (a ``NN_tracks.csv`` or a folder of them: the first, or
    ``recording``) → :class:`DatasetRecording` in the local y-up frame."""
    rid, tracks_file, others = _pick(Path(path), recording)
    folder = tracks_file.parent
    meta_file = folder / f"{rid}_tracksMeta.csv"
    rec_file = folder / f"{rid}_recordingMeta.csv"
    missing = [display_path(p) for p in (meta_file, rec_file) if not p.is_file()]
    if missing:
        raise UserInputError(f"{display_path(tracks_file)}: the recording's meta file(s) "
                             f"{', '.join(missing)} are missing (a levelX recording is "
                             "NN_tracks.csv + NN_tracksMeta.csv + NN_recordingMeta.csv)")
    variant = variant or variant_of(tracks_file)
    if variant not in VARIANTS:
        raise UserInputError(f"{display_path(tracks_file)}: not a levelX tracks file (no "
                             "x/y/width/height nor xCenter/yCenter/heading columns)")
    rec = read_columns(rec_file, {"frameRate": "float64"},
                       optional={"locationId": "int64", "upperLaneMarkings": "string",
                                 "lowerLaneMarkings": "string", "xUtmOrigin": "float64",
                                 "yUtmOrigin": "float64", "orthoPxToMeter": "float64",
                                 "latLocation": "float64", "lonLocation": "float64",
                                 "speedLimit": "float64"},
                       what="levelX recordingMeta")
    fps = float(_meta_value(rec, "frameRate", 25.0))
    if not (fps > 0 and math.isfinite(fps)):
        raise DataValidationError([Problem(display_path(rec_file), f"frameRate {fps} is not a "
                                           "positive number", column="frameRate")])
    if variant == "highd":
        out = _read_highd(tracks_file, meta_file, rec, fps)
    else:
        out = _read_xcenter(tracks_file, meta_file, rec, fps, variant)
    out.files = [tracks_file, meta_file, rec_file]
    out.name = f"{variant}_{rid}"
    if others:
        log.warning("%s holds %d levelX recordings; read %s (--recording NN for another)",
                    display_path(folder), len(others) + 1, rid)
        out.problems.append(f"{display_path(folder)}: {len(others) + 1} recordings ({rid}, "
                            f"{listed(others, 5)}); read "
                            f"{rid} (--recording NN, or give NN_tracks.csv, for another)")
    limit = _meta_value(rec, "speedLimit")
    out.meta = {"recording": rid, "locationId": _meta_value(rec, "locationId"),
                "speedLimit": None if limit is None or not limit > 0 else float(limit),
                "orthoPxToMeter": _meta_value(rec, "orthoPxToMeter")}
    if variant != "highd":
        loc = _meta_value(rec, "locationId")
        out.map_file = find_levelx_map(folder, loc)
        out.map_projection = out.georef
    return out


def _check_unique_ids(meta_file: Path, ids: np.ndarray, column: str) -> None:
    """A tracks meta lists each track once (a second row of an id is refused, naming it)."""
    ids = np.asarray(ids)
    dup = np.flatnonzero(pd.Index(ids).duplicated())
    if len(dup):
        raise DataValidationError([
            Problem(display_path(meta_file), f"track {int(ids[i])} is listed a second time",
                    row=int(i) + 1, column=column) for i in dup[:5]])


def _class_by_track(meta_file: Path, id_column: str, track_id: np.ndarray) -> pd.Categorical:
    """Each row's canonical class from the tracks meta (``car`` for a track it lacks)."""
    meta = read_columns(meta_file, {id_column: "int64", "class": "string"},
                        what="levelX tracksMeta")
    _check_unique_ids(meta_file, meta[id_column], id_column)
    cls = canonical_class(meta["class"])
    if "car" not in cls.categories:
        cls = cls.add_categories(["car"])
    car = list(cls.categories).index("car")
    idx = pd.Index(meta[id_column]).get_indexer(track_id)
    codes = (np.asarray(cls.codes)[np.maximum(idx, 0)] if len(cls.codes)
             else np.full(len(track_id), car))
    if (idx < 0).any():
        missing = np.unique(track_id[idx < 0])
        log.warning("%s: %d track(s) not in the tracks meta (class 'car' assumed), e.g. %s",
                    display_path(meta_file), len(missing), missing[:3].tolist())
        codes = np.where(idx < 0, car, codes)
    return pd.Categorical.from_codes(codes, categories=cls.categories)


def _read_highd(tracks_file: Path, meta_file: Path, rec: dict, fps: float) -> DatasetRecording:
    cols = read_columns(tracks_file, HIGHD_COLUMNS, what="highD tracks")
    checks.check_columns(display_path(tracks_file), cols, positions=("x", "y"),
                         spans={"frame": checks.MAX_RECORDING_S * fps})
    tid = cols["id"]
    meta = read_columns(meta_file, {"id": "int64"}, optional={"class": "string",
                                                             "drivingDirection": "int64"},
                        what="highD tracksMeta")
    _check_unique_ids(meta_file, meta["id"], "id")
    vclass = (_class_by_track(meta_file, "id", tid) if "class" in meta
              else pd.Categorical.from_codes(np.zeros(len(tid), np.int64), ["car"]))
    L, W = cols["width"], cols["height"]  # highD: width = extent along x, height = along y
    xc = cols["x"] + 0.5 * L
    yc = -(cols["y"] + 0.5 * W)  # y-down image-like frame → y up
    vx, vy = cols["xVelocity"], -cols["yVelocity"]
    speed = np.hypot(vx, vy)
    heading = np.arctan2(vy, vx)
    if "drivingDirection" in meta:
        still = speed < 0.1
        if still.any():
            d = per_row(tid[still], meta["id"], meta["drivingDirection"], 2)
            heading[still] = np.where(d == 1, np.pi, 0.0)
    length, width = default_size(vclass, L, W)
    tracks = assemble(frame=cols["frame"], car_id=tid, x=xc, y=yc, heading=heading, speed=speed,
                      length=length, width=width, vclass=vclass, fps=fps,
                      source=display_path(tracks_file))
    strips = highd_lane_strips(rec, xc, L, display_path(tracks_file.with_name(
        tracks_file.name.replace("_tracks.csv", "_recordingMeta.csv"))))
    return DatasetRecording("highd", "", tracks, fps, [], len(tid), lane_strips=strips,
                            kind="freeway")


def _markings(text, source: str = "recordingMeta", column: str = "") -> list[float]:
    """The lane markings' y [m] of a ``;``-separated cell (a cell that is not finite numbers
    within :data:`.checks.MAX_ABS_POSITION` is refused naming ``source`` and ``column``)."""
    if text is None or (isinstance(text, float) and math.isnan(text)):
        return []
    cells = [v.strip() for v in str(text).replace(",", ";").split(";") if v.strip()]
    try:
        marks = [float(v) for v in cells]
    except ValueError:
        marks = []
    if len(marks) != len(cells) or not all(abs(m) <= checks.MAX_ABS_POSITION for m in marks):
        raise DataValidationError([Problem(source, f"lane markings {str(text)[:80]!r} are not "
                                           "';'-separated finite y positions [m]", row=1,
                                           column=column)])
    return sorted(marks)


def highd_lane_strips(rec: dict, xc: np.ndarray, length: np.ndarray,
                      source: str = "recordingMeta") -> list[LaneStrip]:
    """Lane bands between consecutive lane markings (upper: towards −x, lower: towards +x), in
    the y-up local frame, over the x range the vehicles cover (``source``: the recording meta
    file, named in errors)."""
    if len(xc):
        x_min = float(np.floor(np.min(xc - 0.5 * length)))
        x_max = float(np.ceil(np.max(xc + 0.5 * length)))
    else:
        x_min, x_max = 0.0, 400.0
    strips = []
    for key, direction in (("upperLaneMarkings", -1), ("lowerLaneMarkings", +1)):
        marks = _markings(_meta_value(rec, key), source, key)
        for a, b in zip(marks[:-1], marks[1:]):
            strips.append(LaneStrip(x_min, x_max, -b, -a, direction))
    return strips


def _read_xcenter(tracks_file: Path, meta_file: Path, rec: dict, fps: float,
                  variant: str) -> DatasetRecording:
    cols = read_columns(tracks_file, XCENTER_COLUMNS, what=f"{variant} tracks")
    checks.check_columns(display_path(tracks_file), cols, positions=("xCenter", "yCenter"),
                         spans={"frame": checks.MAX_RECORDING_S * fps})
    tid = cols["trackId"]
    vclass = _class_by_track(meta_file, "trackId", tid)
    length, width = default_size(vclass, cols["length"], cols["width"])
    heading = np.radians(cols["heading"])
    speed = np.hypot(cols["xVelocity"], cols["yVelocity"])
    tracks = assemble(frame=cols["frame"], car_id=tid, x=cols["xCenter"], y=cols["yCenter"],
                      heading=heading, speed=speed, length=length, width=width, vclass=vclass,
                      fps=fps, source=display_path(tracks_file))
    georef = None
    problems = []
    x0, y0 = _meta_value(rec, "xUtmOrigin"), _meta_value(rec, "yUtmOrigin")
    if x0 is not None and y0 is not None and math.isfinite(x0) and math.isfinite(y0):
        lon, lat = _meta_value(rec, "lonLocation"), _meta_value(rec, "latLocation")
        if not (_finite(lon) and _finite(lat) and -180 <= lon <= 180 and -90 <= lat <= 90):
            # an empty cell: the levelX recordings are all in Germany, UTM zone 32N
            problems.append(f"recordingMeta latLocation/lonLocation {lat}/{lon} not a place; "
                            "UTM zone 32N assumed")
            lon, lat = 9.0, 50.0
        zone = int((float(lon) + 180.0) // 6.0) + 1
        epsg = (32600 if float(lat) >= 0 else 32700) + zone
        georef = LocalGeoref(f"EPSG:{epsg}", (float(x0), float(y0)),
                             source=f"recordingMeta xUtmOrigin/yUtmOrigin (UTM zone {zone})")
    kind = {"round": "roundabout", "exid": "freeway"}.get(variant, "intersection")
    return DatasetRecording(variant, "", tracks, fps, [], len(tid), georef=georef, kind=kind,
                            problems=problems)


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float, np.floating)) and math.isfinite(v)


def find_levelx_map(folder: Path, location_id) -> Path | None:
    """The Lanelet2 map of a levelX location: ``*.osm`` in the data folder, its parent or a
    ``maps/`` folder beside them, named after the location id when there are several."""
    roots = [folder, folder.parent]
    found: list[Path] = []
    for root in roots:
        found += sorted(root.glob("*.osm"))
        maps = root / "maps"
        if maps.is_dir():
            found += sorted(maps.rglob("*.osm"))
    found = [p for p in dict.fromkeys(found) if not p.name.startswith("._")]
    if not found:
        return None
    if location_id is not None:
        lid = int(location_id)
        named = [p for p in found if re.search(rf"(^|\D)0*{lid}(\D|$)", p.stem)]
        if named:
            return named[0]
    return found[0] if len(found) == 1 else None
