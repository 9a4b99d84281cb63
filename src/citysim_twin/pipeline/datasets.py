"""A recording of another dataset → a site every command works on (scenario + lanes + tracks).

:func:`dataset_site` reads the recording (:func:`citysim_twin.io.datasets.read_dataset`, format
detected or named), then materialises a site folder (in ``<cache>/datasets/<name>-<key>/`` or
``root``), keyed on the input files, so that ``info``, ``replay``, ``conflicts``, ``calibrate``,
``build`` read it as they read a CitySim site:

* a **pseudo pixel frame** over the recording's extent (+ :data:`MARGIN_M`) at
  :data:`PX_PER_M` px/m, image +X along the dataset's local +x, image top-left at
  (x_min − margin, y_max + margin): site metres = local metres shifted, y up — the lane
  polygons live in it, and the official laneId rule labels every row;
* **lanes**: the dataset's Lanelet2 map (vehicle lanelets → polygons, joined into whole lanes
  where one continues another straight on), highD's lane markings
  (one rectangle per lane), else none (``build --from-tracks`` infers them from the tracks);
* the **georeference** from the dataset's own (inD/rounD/exiD: UTM origin; NGSIM: state plane
  fitted from Local→Global) through pyproj: the frame centre's lat/lon and the compass bearing
  of local +x; without one, a placeholder at (0°, 0°) labelled so;
* ``<name>.toml`` (the scenario), ``<name>.lanes.npy``, ``Trajectories/<name>-01.parquet``
  (canonical tracks in the site frame with ``vclass``) and ``dataset.json`` (what was read).

A SITE given to a command may then be the dataset folder itself (:func:`is_dataset_reference`,
``FORMAT:PATH`` to name the format), or the written ``<name>.toml``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, UserInputError, display_path
from citysim_twin.fileio import atomic_dir, to_jsonable
from citysim_twin.geo import Georeference, wrap_angle
from citysim_twin.io.cache import file_fingerprint
from citysim_twin.io.datasets import FORMATS, DatasetRecording, detect_format, read_dataset
from citysim_twin.io.datasets import RECORDING_HELP as RECORDING_HELP  # for the CLI options
from citysim_twin.io.datasets.checks import MAX_REACH_M, undetected_reason
from citysim_twin.io.datasets.lanelet2 import Lanelet, corridors, lanelets_osm, read_lanelet2
from citysim_twin.io.lanes import lane_id_at
from citysim_twin.network.build import build_site
from citysim_twin.network.track_net import TrackNetwork
from citysim_twin.paths import cache_dir
from citysim_twin.scenario import Scenario, load_scenario

log = logging.getLogger(__name__)

PX_PER_M = 10.0
"""Scale [px/m] of the pseudo pixel frame (0.1 m lane polygon resolution)."""
MARGIN_M = 15.0
"""Margin [m] of the pseudo frame around the tracks and lanes."""
SITE_VERSION = 4
"""Bumped when what :func:`dataset_site` writes changes (part of the folder key)."""
DATASET_JSON = "dataset.json"
_REF = re.compile(rf"^({'|'.join(FORMATS)}):(.+)$", re.IGNORECASE)


_RECORDING = re.compile(r"^(.+)#([A-Za-z0-9_.-]+)$")


def parse_reference(ref: str | Path) -> tuple[str | None, Path, str | None]:
    """(format or None, path, recording or None) of ``[FORMAT:]PATH[#RECORDING]`` (``#ID``:
    one recording of a folder or file holding several, ``--recording ID``)."""
    text = str(ref)
    recording = None
    m = _RECORDING.match(text)
    if m and not Path(text).exists():
        text, recording = m.group(1), m.group(2)
    m = _REF.match(text)
    if m:
        return m.group(1).lower(), Path(m.group(2)), recording
    return None, Path(text), recording


def split_reference(ref: str | Path) -> tuple[str | None, Path]:
    """(format or None, path) of ``FORMAT:PATH`` or a plain path (a ``#RECORDING`` dropped)."""
    fmt, path, _ = parse_reference(ref)
    return fmt, path


def is_dataset_reference(ref: str | Path | None) -> bool:
    """True for ``FORMAT:PATH`` and for an existing file/folder of a known dataset (not a
    ``.toml``, not a CitySim folder). A file named as a dataset's tracks file that is not one
    (empty, semicolons, other columns) is a :class:`UserInputError` saying why."""
    if ref is None:
        return False
    fmt, path = split_reference(ref)
    if fmt is not None:
        return True
    if path.suffix == ".toml" or not path.exists():
        return False
    if detect_format(path) is not None:
        return True
    reason = undetected_reason(path)  # named as a dataset's file, but not one: say why
    if reason is not None:
        raise UserInputError(reason)
    return False


@dataclass
class DatasetSite:
    """A materialised dataset site: ``scenario`` (loaded from ``folder/<name>.toml``), the
    ``recording`` folder to read, ``info`` (contents of ``dataset.json``)."""

    scenario: Scenario
    folder: Path
    recording: Path
    info: dict

    @property
    def toml(self) -> Path:
        return self.scenario.path


def _inputs_key(rec_files: list[Path], fmt: str, extra: list[Path]) -> str:
    h = hashlib.sha256(f"{SITE_VERSION}:{fmt}:{PX_PER_M}:{MARGIN_M}".encode())
    for p in [*rec_files, *extra]:
        h.update(str(p.resolve()).encode())
        h.update(file_fingerprint(p).encode())
    return h.hexdigest()[:12]


def _safe(name: str) -> str:
    s = re.sub(r"[^A-Za-z0-9_-]+", "_", name).strip("_")[:48]
    return s or "dataset"


def dataset_site(ref: str | Path, fmt: str | None = None, *, root: str | Path | None = None,
                 name: str | None = None) -> DatasetSite:
    """Read the recording ``ref`` (``[FORMAT:]PATH[#RECORDING]``; ``fmt`` names the format) and
    return its site, writing it unless an up-to-date one exists (``root``: where; default
    ``<cache>/datasets/``)."""
    ref_fmt, path, recording = parse_reference(ref)
    fmt = (fmt or ref_fmt or detect_format(path) or "").lower() or None
    if fmt is None:
        if not path.exists():
            raise UserInputError(f"{display_path(path)}: recording folder or file not found")
        raise UserInputError(f"{display_path(path)}: not a recording of a known dataset "
                             f"({', '.join(FORMATS)}); give --format NAME")
    base = Path(root) if root is not None else cache_dir() / "datasets"
    quick = _quick_key(path, fmt, f"{name}#{recording}")
    known = _indexed(base, quick)
    if known is not None:
        return known
    rec = read_dataset(path, fmt, recording)
    site_name = _safe(name or rec.name)
    extra = [p for p in [rec.map_file, *rec.signal_files] if p is not None]
    key = _inputs_key(rec.files, fmt, extra)
    folder = base / f"{site_name}-{key}"
    toml = folder / f"{site_name}.toml"
    if toml.is_file() and _complete(folder):
        scenario = load_scenario(toml)
        info = json.loads((folder / DATASET_JSON).read_text(encoding="utf-8"))
    else:
        log.info("%s: %s recording %s → site %s", display_path(path), fmt, rec.name, folder)
        with atomic_dir(folder) as stage:
            info = write_site(stage, rec, site_name, source=path)
        scenario = load_scenario(toml)
    site = DatasetSite(scenario, folder, folder, info)
    if one_way_freeway(rec):
        prebuild_one_way(site, key)
    _index(base, quick, folder, key if one_way_freeway(rec) else None)
    return site


def _quick_key(path: Path, fmt: str, name: str | None) -> str:
    """A key of everything a reader of ``path`` could read (the files beside it, its parent's,
    ``maps/`` folders) from their fingerprints, without parsing: a repeated command finds its
    site without reading the recording again."""
    folder = path if path.is_dir() else path.parent
    files = [path] if path.is_file() else []
    for d in (folder, folder.parent):
        files += [p for p in d.iterdir() if p.is_file()] if d.is_dir() else []
    for maps in (folder / "maps", folder.parent / "maps", folder.parent.parent / "maps"):
        if maps.is_dir():
            files += sorted(maps.rglob("*.osm"))
    h = hashlib.sha256(f"{SITE_VERSION}:{fmt}:{name}:{path.resolve()}".encode())
    for p in sorted(set(files)):
        h.update(str(p).encode())
        h.update(file_fingerprint(p).encode())
    return h.hexdigest()[:24]


def _indexed(base: Path, quick: str) -> DatasetSite | None:
    """The site an earlier call wrote for the same inputs (None when gone or incomplete)."""
    entry = base / "index" / f"{quick}.json"
    try:
        ref = json.loads(entry.read_text(encoding="utf-8"))
        folder = Path(ref["folder"])
        info = json.loads((folder / DATASET_JSON).read_text(encoding="utf-8"))
        scenario = load_scenario(folder / f"{info['site']}.toml")
    except (OSError, ValueError, KeyError, UserInputError):
        return None
    if not _complete(folder):
        return None
    if ref.get("network_key") is not None:
        marker = cache_dir() / "networks" / scenario.name / "dataset_key.txt"
        if not marker.is_file() or marker.read_text(encoding="utf-8").strip() != ref["network_key"]:
            return None
    return DatasetSite(scenario, folder, folder, info)


def _complete(folder: Path) -> bool:
    """Whether a written site still holds its ``dataset.json`` and converted tracks (a cache
    cleaned by hand is converted again, not read as an empty recording)."""
    return (folder / DATASET_JSON).is_file() and any((folder / "Trajectories").glob("*.parquet"))


def _index(base: Path, quick: str, folder: Path, network_key: str | None) -> None:
    entry = base / "index" / f"{quick}.json"
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = entry.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"folder": str(folder), "network_key": network_key}),
                   encoding="utf-8")
    os.replace(tmp, entry)


def one_way_freeway(rec: DatasetRecording) -> bool:
    """A freeway whose lanes all drive one way (NGSIM US-101 / I-80): its polygons have no
    opposite carriageway, so the polygon build cannot tell their direction; the vehicles can."""
    return (rec.kind == "freeway" and rec.map_file is None and bool(rec.lane_strips)
            and len({s.direction for s in rec.lane_strips}) == 1)


def prebuild_one_way(site: DatasetSite, key: str) -> None:
    """Build a one-way freeway's network from its lanes and tracks into the cache folder that
    :func:`citysim_twin.network.ensure_network` reuses (once per input key)."""
    folder = cache_dir() / "networks" / site.scenario.name
    marker = folder / "dataset_key.txt"
    if marker.is_file() and marker.read_text(encoding="utf-8").strip() == key and \
            (folder / "build_report.json").is_file():
        return
    log.info("%s: one-way freeway; building its network from the lanes and the vehicles' "
             "directions into %s", site.scenario.name, folder)
    build_site(site.scenario, folder, tracks=TrackNetwork(site_tracks(site),
                                                          lanes_source="dataset lanes"))
    marker.write_text(key + "\n", encoding="utf-8")


def lane_polygons_local(rec: DatasetRecording
                        ) -> tuple[list[np.ndarray], str, list, list[Lanelet]]:
    """(polygons (n, 2) in the local frame [m], where they come from, the lanelet ids of each
    polygon (strip index without a map), the lanelets of a map). Lanelets are joined into lanes
    where one continues another straight on (:func:`~citysim_twin.io.datasets.lanelet2.corridors`)."""
    if rec.map_file is not None:
        lanelets = read_lanelet2(rec.map_file, rec.map_projection)
        lanes = corridors(lanelets)
        return ([poly for poly, _ in lanes], f"Lanelet2 map {display_path(rec.map_file)} "
                f"({len(lanelets)} lanelets joined into {len(lanes)} lanes)",
                [ids for _, ids in lanes], lanelets)
    if rec.lane_strips:
        polys = []
        for s in rec.lane_strips:
            polys.append(np.array([[s.x_min, s.y_high], [s.x_max, s.y_high],
                                   [s.x_max, s.y_low], [s.x_min, s.y_low]], np.float64))
        return polys, "lane markings of the recording meta", list(range(len(polys))), []
    return [], "none (no map in the dataset; `build --from-tracks` infers them)", [], []


def sumo_rate(fps: float, max_frames: int = 30) -> float:
    """``fps`` when some step of 1…``max_frames`` frames is whole milliseconds (SUMO's clock),
    else the nearest whole rate [Hz] (SinD's 29.97/3 = 9.99 Hz → 10 Hz)."""
    for k in range(1, max_frames + 1):
        ms = k / fps * 1000.0
        if abs(ms - round(ms)) < 1e-6:
            return fps
    return float(max(1, round(fps)))


def retime(tracks: pd.DataFrame, fps: float, new_fps: float) -> pd.DataFrame:
    """Tracks sampled at ``fps`` (rows grouped by track, in time order) resampled onto the
    ``new_fps`` grid ``t = k / new_fps`` within each track's span: positions, speeds and
    (unwrapped) headings interpolated linearly in time, other columns from the sample before."""
    if tracks.empty:
        return tracks
    tid = tracks["track_id"].to_numpy()
    t = tracks["frame"].to_numpy(np.float64) / fps
    starts = np.flatnonzero(np.r_[True, tid[1:] != tid[:-1]])
    ends = np.r_[starts[1:], len(tid)]
    k0 = np.ceil(t[starts] * new_fps - 1e-6).astype(np.int64)
    k1 = np.floor(t[ends - 1] * new_fps + 1e-6).astype(np.int64)
    n = np.maximum(k1 - k0 + 1, 0)
    which = np.repeat(np.arange(len(starts)), n)
    k = k0[which] + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
    span = float(t.max() - t.min()) + 10.0  # tracks laid end to end on one time axis
    axis = t + np.repeat(np.arange(len(starts)), ends - starts) * span
    at = k / new_fps + which * span
    before = np.clip(np.searchsorted(axis, at + 1e-9, side="right") - 1, starts[which],
                     ends[which] - 1)
    out = tracks.iloc[before].reset_index(drop=True)
    for col in ("x", "y", "speed"):
        out[col] = np.interp(at, axis, tracks[col].to_numpy(np.float64))
    out["heading"] = wrap_angle(np.interp(at, axis, np.unwrap(tracks["heading"].to_numpy(
        np.float64))))
    out["frame"] = k.astype(np.int32)
    out["t"] = k / new_fps
    return out


def check_lanes_near_tracks(rec: DatasetRecording, polys: list[np.ndarray], refs: list) -> None:
    """Refuse lane polygons reaching farther than :data:`~citysim_twin.io.datasets.checks.
    MAX_REACH_M` from the tracks' median position (a map of another place, a broken node or
    lane marking): they would size the site's pseudo pixel frame."""
    if not polys or rec.tracks.empty:
        return
    cx = float(np.median(rec.tracks["x"].to_numpy()))
    cy = float(np.median(rec.tracks["y"].to_numpy()))
    far = [i for i, p in enumerate(polys)
           if not np.all((np.abs(p[:, 0] - cx) <= MAX_REACH_M) & (np.abs(p[:, 1] - cy) <= MAX_REACH_M))]
    if far:
        where = display_path(rec.map_file) if rec.map_file is not None else (
            display_path(rec.files[-1]) if rec.files else rec.name)
        lanes = ", ".join(str(refs[i]) if i < len(refs) else str(i) for i in far[:5])
        raise UserInputError(
            f"{where}: lane(s) {lanes} (lanelet ids or lane-marking strips) reach more than "
            f"{MAX_REACH_M:g} m from the recording's median position ({cx:.1f}, {cy:.1f}) m: a "
            "map of another place, or a broken node/marking")


def write_site(folder: Path, rec: DatasetRecording, name: str, *, source: Path) -> dict:
    """Write a dataset site (scenario, lanes, canonical Parquet, dataset.json) into ``folder``;
    a recording whose frame rate SUMO cannot step (:func:`sumo_rate`) is resampled first."""
    tracks = rec.tracks
    fps = sumo_rate(rec.fps)
    if fps != rec.fps:
        log.info("%s: %g Hz has no whole-millisecond step; tracks resampled to %g Hz",
                 rec.name, rec.fps, fps)
        tracks = retime(tracks, rec.fps, fps)
        rec.problems.append(f"tracks resampled from {rec.fps:.6g} Hz to {fps:g} Hz (SUMO steps "
                            "whole milliseconds)")
    polys, lanes_source, lane_refs, lanelets = lane_polygons_local(rec)
    check_lanes_near_tracks(rec, polys, lane_refs)
    xs = [tracks["x"].to_numpy()] + [p[:, 0] for p in polys]
    ys = [tracks["y"].to_numpy()] + [p[:, 1] for p in polys]
    x_all, y_all = np.concatenate(xs), np.concatenate(ys)
    if not len(x_all):
        raise UserInputError(f"{display_path(source)}: the recording has no rows")
    x0 = math.floor(float(np.nanmin(x_all)) - MARGIN_M)
    y_top = math.ceil(float(np.nanmax(y_all)) + MARGIN_M)
    width_px = int(math.ceil((float(np.nanmax(x_all)) + MARGIN_M - x0) * PX_PER_M))
    height_px = int(math.ceil((y_top - float(np.nanmin(y_all)) + MARGIN_M) * PX_PER_M))
    # drop lanes whose polygons are degenerate after rounding to pixels
    contours = []
    for p in polys:
        X = np.rint((p[:, 0] - x0) * PX_PER_M).astype(np.int32)
        Y = np.rint((y_top - p[:, 1]) * PX_PER_M).astype(np.int32)
        contours.append(np.stack([X, Y], axis=1).reshape(-1, 1, 2))
    site = tracks.copy()
    site["x"] = site["x"] - x0
    site["y"] = site["y"] - y_top
    for col in [c for c in site.columns if re.fullmatch(r"c[1-4][xy]", c)]:
        site[col] = site[col] - (x0 if col.endswith("x") else y_top)
    if contours:
        X = site["x"].to_numpy() * PX_PER_M
        Y = -site["y"].to_numpy() * PX_PER_M
        site["lane_id"] = lane_id_at([c.reshape(-1, 2).astype(np.float64) for c in contours],
                                     X, Y).astype(np.int32)
    site["vclass"] = site["vclass"].astype(str)
    # georeference: the frame centre on the Earth and the bearing of local +x
    cx, cy = width_px / 2.0, height_px / 2.0
    local_cx, local_cy = x0 + cx / PX_PER_M, y_top - cy / PX_PER_M
    lat, lon, bearing = 0.0, 0.0, 90.0
    geo: dict
    if rec.georef is not None:
        lat, lon, bearing = rec.georef.anchor_wgs84(local_cx, local_cy)
        geo = {"origin_lat": lat, "origin_lon": lon, "anchor_px": [cx, cy],
               "image_x_bearing_deg": bearing, "approximate": False,
               "note": f"from the dataset: {rec.georef.source}"
               + (f" (fit residual {rec.georef.rms_m:.3f} m)" if rec.georef.rms_m is not None
                  else "")}
    else:
        geo = {"origin_lat": 0.0, "origin_lon": 0.0, "anchor_px": [cx, cy],
               "image_x_bearing_deg": 90.0, "approximate": True,
               "note": f"PLACEHOLDER: {rec.format} publishes no georeference; the site sits at "
               "0 N 0 E with local +x east (no OSM build possible)"}
    traj = folder / "Trajectories"
    traj.mkdir()
    site.to_parquet(traj / f"{name}-01.parquet", index=False)
    lanes: dict = {}
    if contours:
        arr = np.empty(len(contours), dtype=object)
        for i, c in enumerate(contours):
            arr[i] = c
        np.save(folder / f"{name}.lanes.npy", arr, allow_pickle=True)
        lanes = {"file": f"{name}.lanes.npy", "count": len(contours)}
        if rec.kind == "freeway":
            lanes["mainline"] = list(range(len(contours)))
    raw = {
        "site": {"name": name, "paper_name": f"{rec.format} {rec.name}", "repo_name": name,
                 "kind": rec.kind, "signalized": False,
                 "description": f"{rec.format} recording {display_path(source)} (converted by "
                 "citysim-twin; not CitySim data)"},
        "data": {"folder_names": [name], "trajectory_patterns": ["*-[0-9][0-9].parquet"],
                 "recording": "."},
        "frame": {"width_px": width_px, "height_px": height_px, "fps": float(fps)},
        "scale": {"px_per_m": PX_PER_M, "known": True},
        "georeference": geo,
    }
    if lanes:
        raw["lanes"] = lanes
    if lanelets:
        # a Lanelet2 map knows each lane's direction: the network is built from an OSM
        # reconstruction of the lanelets' centre-lines (successors share nodes)
        georef = Georeference.from_anchor(
            origin_lat=lat, origin_lon=lon, px_per_m=PX_PER_M, image_x_bearing_deg=bearing,
            anchor_px=(cx, cy))

        def to_wgs84(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return georef.site_to_wgs84(np.asarray(x) - x0, np.asarray(y) - y_top)

        osm = folder / f"{name}.lanelets.osm"
        w_m, h_m = width_px / PX_PER_M + 1.0, height_px / PX_PER_M + 1.0
        corners = np.array([[x0 - 1, y_top + 1], [x0 + w_m, y_top + 1], [x0 + w_m, y_top - h_m],
                            [x0 - 1, y_top - h_m]])
        highway = "motorway" if rec.kind == "freeway" else "primary"
        osm.write_text(lanelets_osm(lanelets, to_wgs84, frame=corners, highway=highway),
                       encoding="utf-8")
        raw["build"] = {"osm": osm.name, "reconstruction": True, "refine": False}
    (folder / f"{name}.toml").write_text(
        f"# {rec.format} recording as a citysim-twin site (written by citysim-twin; pseudo "
        f"pixel frame at {PX_PER_M:g} px/m)\n" + to_toml(raw), encoding="utf-8")
    info = rec.describe() | {
        "source": str(source), "site": name, "lanes_source": lanes_source,
        "lane_refs": lane_refs, "frame_origin_local_m": [x0, y_top], "px_per_m": PX_PER_M,
        "rows": int(len(site)), "vehicles": int(site["track_id"].nunique()),
        "site_version": SITE_VERSION,
    }
    (folder / DATASET_JSON).write_text(json.dumps(to_jsonable(info), indent=2, sort_keys=True)
                                       + "\n", encoding="utf-8")
    return info


def to_toml(raw: dict) -> str:
    """TOML text of ``{section: {key: value}}`` (str, bool, int, float, lists of those)."""
    out = []
    for section, table in raw.items():
        out.append(f"\n[{section}]")
        for key, value in table.items():
            out.append(f"{key} = {_toml_value(value)}")
    return "\n".join(out).lstrip("\n") + "\n"


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return json.dumps(str(v))


def is_dataset_site(scenario: Scenario) -> bool:
    """True when ``scenario`` was written by :func:`dataset_site` (its folder has
    ``dataset.json``)."""
    return (scenario.path.parent / DATASET_JSON).is_file()


def dataset_source(scenario: Scenario) -> Path | None:
    """The file or folder the user gave for a dataset site (``dataset.json``'s ``source``), or
    None for any other site: what messages about its converted recording name."""
    if not is_dataset_site(scenario):
        return None
    try:
        info = json.loads((scenario.path.parent / DATASET_JSON).read_text(encoding="utf-8"))
        return Path(info["source"])
    except (OSError, ValueError, KeyError, TypeError):
        return None


def in_user_terms(exc: UserInputError, scenario: Scenario) -> UserInputError:
    """``exc`` about a dataset site's converted files (in the cache) restated on the user's
    input (:func:`dataset_source`): the converted file is named after it, in brackets, with the
    row of the converted table; ``exc`` itself for any other site."""
    source = dataset_source(scenario)
    if source is None:
        return exc
    folder = scenario.path.parent
    user = display_path(source)
    names = sorted({display_path(folder), str(folder), str(folder.resolve())}, key=len,
                   reverse=True)

    where = re.compile("(" + "|".join(re.escape(n) for n in names) + r")([/\\][^\s:,;()']*)?")

    def restate(text: str) -> str:
        def one(m: re.Match) -> str:
            rest = (m.group(2) or "").lstrip("/\\")
            return f"{user} (converted{' to ' + rest if rest else ''})"
        return where.sub(one, text)

    if isinstance(exc, DataValidationError):
        return DataValidationError([replace(p, file=restate(p.file)) for p in exc.problems])
    text = restate(str(exc))
    return type(exc)(text) if text != str(exc) else exc


def site_tracks(site: DatasetSite) -> pd.DataFrame:
    """The site's canonical tracks (site frame, with ``vclass``)."""
    return pd.read_parquet(next((site.folder / "Trajectories").glob("*.parquet")))


NOT_SUMO_VEHICLES = ("pedestrian",)
"""Classes a replay leaves out: SUMO moves vehicles on lanes; pedestrians stay in the observed
tracks (and in the conflict analysis)."""


def replayable(tracks: pd.DataFrame) -> tuple[pd.DataFrame, int]:
    """(tracks without pedestrians, number of pedestrians left out); tables without a
    ``vclass`` column are returned as they are."""
    if "vclass" not in tracks.columns:
        return tracks, 0
    walking = tracks["vclass"].astype(str).isin(NOT_SUMO_VEHICLES).to_numpy()
    if not walking.any():
        return tracks, 0
    left_out = int(tracks.loc[walking, "track_id"].nunique())
    return tracks[~walking].reset_index(drop=True), left_out
