"""The ``lanes infer`` job, and :func:`site_with_lanes`: a scenario with lanes, inferred from its
recording when it has no lane file.

:func:`infer_site_lanes` reads the recording (``--data`` or the site's sample), infers lanes and
movements (:mod:`citysim_twin.lane_inference`) and writes into ``<out>/<site>/``, as one output
set: ``<site>.lanes.npy`` (CitySim polygon layout, the recording's pixel frame: lanes, then for
intersections the junction areas), ``<site>.lanes.geojson`` (WGS84), ``lanes.png``,
``movements.csv`` and ``lanes_report.json`` (last). When the scenario has a lane file, the report
also compares the inferred lanes with it (:mod:`citysim_twin.lane_inference.evaluate`): on the
polygons outside the junction areas (role other than ``junction`` and less than half inside the
inferred junction areas) that at least :data:`MIN_REFERENCE_VEHICLES` vehicles travel along.

:func:`site_with_lanes` is what jobs call when they need lanes::

    scenario, source = site_with_lanes(scenario, recording, out=Path("out"))
    # source: "lane file" (unchanged) or "inferred from tracks" (a copy whose [lanes] section
    # names <out>/<site>/<site>.lanes.npy, with its count and roles)

Inferred lanes are cached in ``<out>/<site>/`` and reused while the recording's hash (of its
trajectory files) is the one in ``lanes_report.json``.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from shapely import contains_xy
from shapely.geometry import Polygon

from citysim_twin.errors import CitySimTwinError, UserInputError, display_path
from citysim_twin.fileio import OutputSet, sha256_file
from citysim_twin.io.citysim import find_recording
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.lane_inference import (
    InferredLanes,
    LaneSettings,
    assign_roles,
    evaluate,
    infer_lanes,
    junction_areas,
    lanes_section,
    movements,
)
from citysim_twin.lane_inference.evaluate import strip_length
from citysim_twin.lane_inference.outputs import (
    contours_px,
    lane_rings_m,
    write_geojson,
    write_movements_csv,
    write_npy,
    write_png,
)
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.datasets import is_dataset_reference
from citysim_twin.pipeline.georef import RecordingRead, read_recording, recording_entry
from citysim_twin.pipeline.info import infer_site
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

__all__ = ["LanesInferJob", "LanesInferResult", "infer_site_lanes", "site_with_lanes",
           "LANE_FILE", "INFERRED"]

REPORT_JSON = "lanes_report.json"
MOVEMENTS_CSV = "movements.csv"
PNG = "lanes.png"
LANE_FILE = "lane file"
INFERRED = "inferred from tracks"
MIN_REFERENCE_VEHICLES = 5
"""A reference polygon counts when at least this many vehicles travel along it."""
TRAVEL_M = 20.0
"""A vehicle travels along a polygon when it drives this far [m] in it (or half its length)."""


@dataclass(frozen=True)
class LanesInferJob:
    """``site``: a site name, scenario ``.toml`` or a recording folder (its site told by its
    name); ``data``: the recording (default: the site's sample, or the folder given as site);
    ``out``: output root; ``settings``: the inference parameters."""

    site: str | Path
    data: str | Path | None = None
    out: Path = Path("out")
    settings: LaneSettings = field(default_factory=LaneSettings)


@dataclass
class LanesInferResult(JobResult):
    """``report`` = ``lanes_report.json``; ``lanes`` what was inferred; ``scenario`` the site
    with its [lanes] pointing at the inferred file; ``folder`` the site folder."""

    lanes: InferredLanes | None = None
    scenario: Scenario | None = None
    folder: Path = field(default_factory=Path)


def _site_and_data(site: str | Path, data: str | Path | None) -> tuple[Scenario, str | Path | None]:
    """The scenario of a site name / .toml / recording folder, and the recording to read."""
    p = Path(site)
    if is_dataset_reference(site):  # another dataset's recording is a site of its own
        return load_site(site), data
    if p.suffix != ".toml" and p.exists():
        if not p.is_dir() and not p.is_file():
            raise UserInputError(f"{display_path(p)}: not a recording folder or file")
        return infer_site(p.resolve()), data if data is not None else p
    return load_site(site), data


def recording_hash(recording: RecordingRead, scenario: Scenario) -> str:
    """sha256 over the recording's trajectory files (name and content)."""
    path = recording.path
    if path.is_dir():
        files = sorted(find_recording(path, scenario).trajectory_files)
    else:
        files = [path]
    h = hashlib.sha256()
    for f in files:
        h.update(Path(f).name.encode() + b"\0" + sha256_file(f).encode() + b"\n")
    return h.hexdigest()


def _reference(scenario: Scenario, inferred: InferredLanes,
               georef) -> tuple[list[np.ndarray], list[int]] | None:
    """(polygons [m], travelled non-junction indices) of the scenario's lane file, if usable."""
    if not has_lane_file(scenario):
        return None
    polys = site_lane_polygons(scenario)
    rings = [np.column_stack(georef.px_to_site(p[:, 0], p[:, 1])) for p in polys]
    smp = inferred.samples
    X, Y = georef.site_to_px(smp.x, smp.y)
    lab = lane_id_at(polys, X, Y)
    ok = lab >= 0
    # metres each vehicle drove inside each polygon: a vehicle travels a polygon when it drives
    # along it (>= TRAVEL_M, or half the polygon's length), not when it clips a corner
    along = pd.DataFrame({"lane": lab[ok], "track": smp.track[ok], "m": smp.w[ok]})
    along = along.groupby(["lane", "track"], sort=True)["m"].sum().reset_index()
    need = np.array([min(TRAVEL_M, 0.5 * strip_length(Polygon(r))) for r in rings])
    along = along[along["m"].to_numpy() >= need[along["lane"].to_numpy()]]
    vehicles = along.groupby("lane").size()
    roles = lane_roles(scenario)
    ref = [k for k in range(len(polys))
           if roles.role(k) != "junction" and int(vehicles.get(k, 0)) >= MIN_REFERENCE_VEHICLES
           and junction_share(inferred, rings[k]) < 0.5]
    return rings, ref


def junction_share(inferred: InferredLanes, ring: np.ndarray) -> float:
    """Share of a polygon's area [0, 1] inside the inferred junction areas (on the junction
    grid's cell centres)."""
    mask = inferred.mask
    lo = ring.min(axis=0)
    hi = ring.max(axis=0)
    xs = np.arange(lo[0], hi[0] + mask.cell, mask.cell / 2)
    ys = np.arange(lo[1], hi[1] + mask.cell, mask.cell / 2)
    gx, gy = np.meshgrid(xs, ys)
    inside = contains_xy(Polygon(ring), gx.ravel(), gy.ravel())
    if not inside.any():
        return 0.0
    return float(mask.contains(gx.ravel()[inside], gy.ravel()[inside]).mean())


def has_lane_file(scenario: Scenario) -> bool:
    """True when the scenario names a lane file that loads and passes its checks."""
    if scenario.lanes_path is None or not Path(scenario.lanes_path).is_file():
        return False
    try:
        site_lane_polygons(scenario)
    except CitySimTwinError as exc:
        log.warning("%s: lane file not usable (%s)", scenario.name, exc)
        return False
    return True


def _support(inferred: InferredLanes, tracks: pd.DataFrame, georef, n_lanes: int) -> np.ndarray:
    """Rows and vehicles of every lane (all rows, the laneId rule on the inferred polygons);
    returns the samples' lane labels."""
    polys = [p.reshape(-1, 2).astype(np.float64) for p in inferred.polygons_px[:n_lanes]]
    if not polys:
        return np.full(len(inferred.samples.x), -1, np.int32)
    X, Y = georef.site_to_px(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    lab = lane_id_at(polys, X, Y)
    rows = np.bincount(lab[lab >= 0], minlength=n_lanes)
    tid = tracks["track_id"].to_numpy()
    ok = lab >= 0
    pairs = np.unique(np.column_stack([lab[ok].astype(np.int64), tid[ok]]), axis=0)
    vehicles = np.bincount(pairs[:, 0], minlength=n_lanes) if len(pairs) else np.zeros(n_lanes, int)
    for i, lane in enumerate(inferred.lanes):
        lane.rows = int(rows[i])
        lane.vehicles = int(vehicles[i])
    return lab[inferred.samples.row]


def _order_for_roles(inferred: InferredLanes, kind: str) -> None:
    """Intersection lanes ordered approach, right-turn (ranges in [lanes]); stable otherwise."""
    if kind == "freeway":
        return
    rank = {"approach": 0, "right_turn": 1}
    inferred.lanes.sort(key=lambda lane: rank.get(lane.role, 2))


def infer_site_lanes(job: LanesInferJob) -> LanesInferResult:
    """Infer, compare (when the site has a lane file) and write; see the module docstring."""
    t0 = time.perf_counter()
    scenario, data = _site_and_data(job.site, job.data)
    out_dir = site_folder(job.out, scenario.name)
    recording = read_recording(scenario, data)
    return _infer_and_write(scenario, recording, out_dir, job.settings, t0)


def _check_support(inferred: InferredLanes, settings: LaneSettings, label: str) -> None:
    """Too little traffic says so (after :func:`_support`): no lane travelled by
    ``settings.min_vehicles`` vehicles is a :class:`UserInputError`; single lanes below it are
    named in a warning."""
    need = settings.min_vehicles
    support = [int(lane.vehicles) for lane in inferred.lanes]
    if max(support) < need:
        raise UserInputError(
            f"{label}: too little traffic to infer lanes: no lane is travelled by {need} or more "
            f"vehicles (min_vehicles; the best has {max(support)}); give a longer recording or "
            "a lane file")
    weak = [i for i, n in enumerate(support) if n < need]
    if weak:
        log.warning("%s: lane(s) %s are travelled by fewer than %d vehicles (%s): too little "
                    "traffic to trust them", label, ", ".join(map(str, weak)), need,
                    ", ".join(str(support[i]) for i in weak))


def _infer_and_write(scenario: Scenario, recording: RecordingRead, out_dir: Path,
                     settings: LaneSettings, t0: float) -> LanesInferResult:
    tracks = recording.tracks
    georef = recording.georef
    inferred = infer_lanes(tracks, settings=settings, source=recording.label)
    if not inferred.lanes:
        raise UserInputError(f"{recording.label}: no lane could be inferred (too few moving "
                             "vehicles along any path)")
    assign_roles(inferred.lanes, scenario.kind)
    _order_for_roles(inferred, scenario.kind)
    with_junctions = scenario.kind != "freeway"
    rings = lane_rings_m(inferred, with_junctions)
    inferred.polygons_px = contours_px(rings, georef, scenario.frame_size_px)
    labels = _support(inferred, tracks, georef, len(inferred.lanes))
    _check_support(inferred, settings, recording.label)
    inferred.movements = movements(inferred.samples, labels, inferred.lanes)
    n_j = len(inferred.junctions) if with_junctions else 0
    roles = [lane.role for lane in inferred.lanes]
    section = lanes_section(roles, scenario.kind, n_j)
    name = scenario.name
    npy_name = f"{name}.lanes.npy"
    report: dict = {
        "site": name,
        "source": recording.label,
        "synthetic": bool(tracks.attrs.get("synthetic", False)),
        "recording_sha256": recording_hash(recording, scenario),
        "method": "moving samples; junction areas where directions disperse; strips along "
                  "reference paths; lanes = peaks of the lateral-offset distribution "
                  "(lane_inference)",
        "settings": settings.describe(),
        "georeference": recording_entry(recording),
        "lanes_inferred": len(inferred.lanes),
        "junction_areas": n_j,
        "lane_file": npy_name,
        "lanes_section": {"count": len(inferred.polygons_px)} | section,
        "lanes": [lane.describe(i) for i, lane in enumerate(inferred.lanes)],
        "movements": [m.describe() for m in inferred.movements],
    }
    reference = _reference(scenario, inferred, georef)
    if reference is not None:
        rings_ref, ref_ids = reference
        ev = evaluate(inferred.lanes, rings_ref, ref_ids, junctions_m=junction_areas(
            rings_ref, lane_roles(scenario), inferred.junctions))
        report["reference"] = {"lane_file": display_path(Path(str(scenario.lanes_path)))} | ev.figures()
        report |= {k: ev.figures()[k] for k in
                   ("lanes_matched_fraction", "offset_mean_m", "offset_p95_m",
                    "width_error_mean_m")}
    with OutputSet(out_dir, "lanes", last=[REPORT_JSON]) as outputs:
        staged = {
            "lanes": write_npy(outputs.path / npy_name, inferred.polygons_px),
            "geojson": write_geojson(outputs.path / f"{name}.lanes.geojson", inferred, georef,
                                     approximate=scenario.georef is georef or
                                     recording.georef_source != "fitted",
                                     with_junctions=with_junctions),
            "movements": write_movements_csv(outputs.path / MOVEMENTS_CSV, inferred.movements),
            "png": write_png(outputs.path / PNG, inferred,
                             f"{name}: {len(inferred.lanes)} lanes inferred from "
                             f"{recording.label}"),
        }
        report["seconds"] = time.perf_counter() - t0
        path = outputs.path / REPORT_JSON
        path.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        staged["report"] = path
    paths = {role: outputs.final(p) for role, p in staged.items()}
    log.info("lanes infer %s: %d lane(s) in %.1f s", name, len(inferred.lanes), report["seconds"])
    return LanesInferResult(report, paths, lanes=inferred,
                            scenario=with_inferred_lanes(scenario, paths["lanes"], report),
                            folder=out_dir)


def with_inferred_lanes(scenario: Scenario, lane_file: Path, report: dict) -> Scenario:
    """A copy of ``scenario`` whose ``[lanes]`` names ``lane_file`` with the report's count and
    roles."""
    section = dict(report["lanes_section"])
    raw_lanes = {"file": str(lane_file)} | section
    lanes = replace(
        scenario.lanes, file=str(lane_file), count=int(section["count"]),
        mainline=tuple(section.get("mainline", ())), auxiliary=tuple(section.get("auxiliary", ())),
        ramps=tuple(section.get("ramps", ())),
        approach=tuple(section["approach"]) if "approach" in section else None,
        right_turn_channels=(tuple(section["right_turn_channels"])
                             if "right_turn_channels" in section else None),
        junction_regions=(tuple(section["junction_regions"])
                          if "junction_regions" in section else None),
    )
    raw = dict(scenario.raw) | {"lanes": raw_lanes}
    return replace(scenario, lanes_path=Path(lane_file), lanes=lanes, raw=raw)


def site_with_lanes(scenario: Scenario, recording: RecordingRead | str | Path | None = None, *,
                    out: Path = Path("out")) -> tuple[Scenario, str]:
    """``(scenario, "lane file")`` when the scenario has a usable lane file; else lanes inferred
    from ``recording`` (a :class:`RecordingRead`, a path, or None for the site's default
    recording), cached in ``<out>/<site>/`` and reused while the recording's hash matches:
    ``(copy with [lanes] on the inferred file, "inferred from tracks")``."""
    if has_lane_file(scenario):
        return scenario, LANE_FILE
    t0 = time.perf_counter()
    if not isinstance(recording, RecordingRead):
        recording = read_recording(scenario, recording)
    out_dir = site_folder(out, scenario.name)
    lane_file = out_dir / f"{scenario.name}.lanes.npy"
    report_file = out_dir / REPORT_JSON
    digest = recording_hash(recording, scenario)
    if lane_file.is_file() and report_file.is_file():
        try:
            cached = json.loads(report_file.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            cached = {}
        if cached.get("recording_sha256") == digest and "lanes_section" in cached:
            log.info("%s: reusing the lanes inferred in %s", scenario.name, display_path(lane_file))
            return with_inferred_lanes(scenario, lane_file, cached), INFERRED
    result = _infer_and_write(scenario, recording, out_dir, LaneSettings(), t0)
    assert result.scenario is not None
    return result.scenario, INFERRED


def inferred_lanes(tracks: pd.DataFrame, lane_scenario: Scenario,
                   recording: RecordingRead) -> tuple[pd.DataFrame, dict]:
    """``tracks`` with ``lane_id`` = the inferred lane polygon of each row (official rule, in
    the recording's pixel frame; junction areas −1 so episodes end there) and report facts."""
    polygons = site_lane_polygons(lane_scenario)
    X, Y = recording.georef.site_to_px(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    lane = np.asarray(lane_id_at(polygons, X, Y), np.int64)
    junction = lane_scenario.lanes.junction_regions
    if junction is not None:
        lane[(lane >= junction[0]) & (lane <= junction[1])] = -1
    out = tracks.copy()
    out["lane_id"] = lane.astype(tracks["lane_id"].dtype)
    out.attrs = dict(tracks.attrs)
    return out, {"lane_file": str(lane_scenario.lanes_path), "polygons": len(polygons),
                 "junction_regions": list(junction) if junction is not None else None,
                 "rows_on_lane": float((lane >= 0).mean()) if len(lane) else 0.0}


def recording_lanes(scenario: Scenario, recording: RecordingRead, *,
                    out: Path = Path("out")) -> tuple[pd.DataFrame, Scenario, dict]:
    """(tracks with a lane id per row, the scenario whose ``[lanes]`` roles name those ids,
    report entry ``{"lanes_source": ...}``) for a job that needs lanes (conflict roles).

    A site with a lane file keeps the recording's lanes; else lanes are inferred from the
    tracks (:func:`site_with_lanes`) and every row labelled by them; when inference fails the
    tracks are returned as they are with ``"lanes_source": "none"`` and the reason (the TTC /
    PET analysis itself needs no lanes)."""
    if has_lane_file(scenario):
        return recording.tracks, scenario, {"lanes_source": LANE_FILE}
    try:
        lane_scenario, source = site_with_lanes(scenario, recording, out=out)
    except CitySimTwinError as exc:
        log.warning("%s: no lanes inferred from the tracks (%s); events get no lane roles",
                    scenario.name, exc)
        return recording.tracks, scenario, {"lanes_source": "none", "why": str(exc)}
    if source != INFERRED:
        return recording.tracks, lane_scenario, {"lanes_source": source}
    labelled, facts = inferred_lanes(recording.tracks, lane_scenario, recording)
    return labelled, lane_scenario, {"lanes_source": INFERRED, "lanes": facts}
