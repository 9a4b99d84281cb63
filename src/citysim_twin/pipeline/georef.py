"""The georeference of a recording, as every job uses it: read → fitted frame → network → report.

The reader fits the recording's pixel scale (pixels vs feet columns) and, with Lat/Lon columns,
its WGS84 similarity (:attr:`citysim_twin.io.citysim.ReadReport.georef`). A job on that recording
uses that fitted georeference: the network is built in it (lane polygons px → metres, site →
local) unless it agrees with the scenario's estimate to within :data:`FRAME_TOLERANCE_M` over the
whole drone frame, in which case the site network (built with the scenario's) is reused, so
that recordings made in the scenario's own frame (the synthetic samples) keep the shared build.
Reports record it as ``"georeference": {..., "source": "fitted" | "scenario estimate"}``.
"""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.export.frame import proj_origin
from citysim_twin.fileio import sha256_file
from citysim_twin.geo import Georeference, GeorefFit
from citysim_twin.io.citysim import ReadReport, read_tracks
from citysim_twin.io.signals.segments import read_segment_logs
from citysim_twin.network import BuiltNetwork, ensure_network
from citysim_twin.network.build import code_hash, load_built, site_inputs
from citysim_twin.network.netxml import read_location
from citysim_twin.pipeline.common import is_net_scenario
from citysim_twin.pipeline.datasets import dataset_source, in_user_terms
from citysim_twin.pipeline.lane_check import check_lane_polygons
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

FRAME_TOLERANCE_M = 0.01
"""Largest displacement [m] (frame corners and centre, pixels and site metres → local) at which a
recording's fitted georeference still counts as the scenario's for the network build."""
FITTED = "fitted"
SCENARIO_ESTIMATE = "scenario estimate"
NET_PROJECTION = "network projection"
"""``network_frame`` of a job on a given or user-built net: the net's own projection and offset."""
ORIGIN_TOLERANCE_DEG = 1e-7
"""Two tmerc origins closer than this [deg] (about 1 cm) are the same projection."""


def georef_source(report: ReadReport) -> str:
    """``"fitted"`` when the reader fitted the pixel scale or a WGS84 transform to the data,
    else ``"scenario estimate"`` (the reader's own ``georef_source`` when it has one)."""
    own = getattr(report, "georef_source", None)
    if isinstance(own, str):
        return own
    fitted = report.ft_per_px is not None or report.georef.fit is not None
    return FITTED if fitted else SCENARIO_ESTIMATE


def frame_difference_m(a: Georeference, b: Georeference, frame_size_px: tuple[int, int]) -> float:
    """Largest distance [m] between where ``a`` and ``b`` put the frame's corners and centre in
    local metres, both as pixels (lane polygons) and as site metres (tracks)."""
    w, h = frame_size_px
    X = np.array([0.0, w, w, 0.0, w / 2])
    Y = np.array([0.0, 0.0, h, h, h / 2])
    site_a = a.px_to_site(X, Y)
    ea, na = a.site_to_local(*site_a)
    eb, nb = b.site_to_local(*b.px_to_site(X, Y))
    es, ns = b.site_to_local(*site_a)
    return float(max(np.hypot(ea - eb, na - nb).max(), np.hypot(ea - es, na - ns).max()))


@dataclass
class RecordingRead:
    """A resolved and read recording: where it is, its canonical tracks and the read report;
    ``source``: the user's file or folder it was converted from (a dataset site), else None."""

    path: Path
    tracks: pd.DataFrame
    read: ReadReport
    source: Path | None = None

    @property
    def georef(self) -> Georeference:
        """The recording's georeference (scenario's with the fitted scale / WGS84 transform)."""
        return self.read.georef

    @property
    def georef_source(self) -> str:
        return georef_source(self.read)

    @property
    def label(self) -> str:
        """The recording's path as shown to users: the file or folder they gave (a dataset
        site's input, not its converted copy in the cache)."""
        return display_path(self.source if self.source is not None else self.path)


def read_recording(scenario: Scenario, data: str | Path | None = None, *,
                   strict: bool = False) -> RecordingRead:
    """Resolve (``data`` or the site's default recording) and read a recording."""
    try:
        path = resolve_recording(scenario, data)
        tracks, report = read_tracks(path, scenario, strict=strict)
        check_lane_polygons(scenario, tracks, report, strict=strict)
    except UserInputError as exc:  # a dataset site's converted copy: named by the user's input
        raise in_user_terms(exc, scenario) from None
    own = scenario.recording_dir is not None and path.resolve() == scenario.recording_dir.resolve()
    source = dataset_source(scenario) if own else None
    return RecordingRead(path, tracks, report, source)


def read_track_file(scenario: Scenario, path: str | Path) -> RecordingRead:
    """Read one track file (CitySim ``.csv``/``.csv.gz`` or ``.parquet``, e.g. replay output)."""
    path = Path(path)
    if not path.is_file():
        raise UserInputError(f"{display_path(path)}: track file not found (--tracks)")
    tracks, report = read_tracks(path, scenario)
    return RecordingRead(path, tracks, report)


@dataclass(frozen=True)
class FramedNetwork:
    """A network and the georeference entry of the report of a job on it.

    ``built.georef`` is the frame the job uses (site ↔ SUMO net, px ↔ site).
    """

    built: BuiltNetwork
    entry: dict


def network_georef(scenario: Scenario,
                   recording: RecordingRead) -> tuple[Georeference | None, float]:
    """(georeference to build ``scenario``'s network in for ``recording`` — None: the scenario's
    own —, largest frame difference [m] between the recording's and the scenario's)."""
    difference = frame_difference_m(recording.georef, scenario.georef, scenario.frame_size_px)
    if recording.georef_source == FITTED and difference > FRAME_TOLERANCE_M:
        log.info("%s: the fitted georeference differs from the scenario's by up to %.3f m; the "
                 "network is built in the fitted frame", recording.label, difference)
        return recording.georef, difference
    return None, difference


def network_for(scenario: Scenario, recording: RecordingRead | None = None,
                network_dir: str | Path | None = None) -> FramedNetwork:
    """The network of ``scenario`` in the frame of ``recording``'s fitted georeference.

    Without a recording, or when its georeference is within :data:`FRAME_TOLERANCE_M` of the
    scenario's, the site network (``network_dir`` or the cache); otherwise a build keyed on the
    fitted georeference (``network_dir`` or ``<cache>/networks/<site>@<hash>/``).
    """
    if recording is None:
        built = ensure_network(scenario, network_dir)
        entry = built.georef.describe() | {"source": SCENARIO_ESTIMATE, "network_frame": "scenario"}
        return FramedNetwork(built, entry)
    override, difference = network_georef(scenario, recording)
    built = ensure_network(scenario, network_dir, georef=override)
    entry = recording.georef.with_net_offset(built.georef.net_offset).describe() | {
        "source": recording.georef_source,
        "network_frame": "scenario" if override is None else "fitted",
        "scenario_difference_m": difference,
        "tolerance_m": FRAME_TOLERANCE_M,
    }
    return FramedNetwork(built, entry)


def recording_entry(recording: RecordingRead) -> dict:
    """Georeference entry of a job that uses no network (conflicts, calibrate)."""
    return recording.georef.describe() | {"source": recording.georef_source}


# ---- any built net: the frame from the net's own <location> ------------------------------------
def reframe(georef: Georeference, origin: tuple[float, float],
            frame_size_px: tuple[int, int]) -> tuple[Georeference, float]:
    """``georef`` re-expressed on the local transverse Mercator centred on ``origin`` (lat, lon)
    [deg]: the same WGS84 positions of the drone frame (a 5 x 5 grid of pixels, through
    WGS84), as a similarity site → new local frame. Returns (georeference, largest residual [m]
    of that similarity over the grid — tmerc to tmerc is conformal, so millimetres over a
    frame). Scale fit, WGS84 fit quality and ``approximate`` are kept."""
    w, h = frame_size_px
    X, Y = np.meshgrid(np.linspace(0.0, w, 5), np.linspace(0.0, h, 5))
    x, y = georef.px_to_site(X.ravel(), Y.ravel())
    lon, lat = georef.site_to_wgs84(x, y)
    moved = replace(georef, origin_lat=float(origin[0]), origin_lon=float(origin[1]),
                    fit=None).fitted_to_wgs84(x, y, lon, lat)
    residual = moved.fit.max_m if moved.fit is not None else 0.0
    return replace(moved, approximate=georef.approximate, fit=georef.fit), float(residual)


def georef_on_net(georef: Georeference, net_file: str | Path,
                  frame_size_px: tuple[int, int]) -> tuple[Georeference, dict]:
    """(``georef`` in the frame of ``net_file``: its ``<location>`` projection and netOffset,
    facts for the report).

    A net projected on another local transverse Mercator than ``georef``'s (a plain OSM build:
    tmerc at the extract's centre; another site's build) gets :func:`reframe`; a net without a
    projection (``!``, e.g. netgenerate) is taken to be in ``georef``'s frame (stated in the
    facts); any other projection is refused (the local frame would not be a tmerc).
    """
    location = read_location(net_file)
    proj, offset = location.proj, location.net_offset
    facts: dict = {"network": str(net_file), "net_projection": proj,
                   "net_offset": [float(v) for v in offset]}
    if proj in ("", "!"):
        return georef.with_net_offset(offset), facts | {
            "reframed": False, "note": "the network has no projection: the site's frame is assumed"}
    origin = proj_origin(proj)
    if origin is None:
        raise UserInputError(
            f"{display_path(net_file)}: the network's projection {proj!r} is not a local "
            "transverse Mercator (+proj=tmerc +lat_0 +lon_0); rebuild it with citysim-twin build "
            "(or netconvert --proj '+proj=tmerc +lat_0=... +lon_0=...')")
    if (abs(origin[0] - georef.origin_lat) < ORIGIN_TOLERANCE_DEG
            and abs(origin[1] - georef.origin_lon) < ORIGIN_TOLERANCE_DEG):
        return georef.with_net_offset(offset), facts | {"reframed": False}
    moved, residual = reframe(georef, origin, frame_size_px)
    log.info("%s: the net's projection is centred at %.7f, %.7f: the recording's frame is "
             "re-expressed on it (residual %.4f m)", display_path(net_file), origin[0],
             origin[1], residual)
    return moved.with_net_offset(offset), facts | {"reframed": True,
                                                   "reframe_residual_max_m": residual}


def build_net_file(folder: str | Path, name: str | None = None) -> Path | None:
    """The ``.net.xml`` of a finished build in ``folder`` (``<name>.net.xml``, or the only
    ``*.net.xml``; with its ``build_report.json``), else None."""
    folder = Path(folder)
    if not (folder / "build_report.json").is_file():
        return None
    if name is not None and (folder / f"{name}.net.xml").is_file():
        return folder / f"{name}.net.xml"
    nets = sorted(folder.glob("*.net.xml"))
    return nets[0] if len(nets) == 1 else None


def built_from_file(net_file: Path, georef: Georeference) -> BuiltNetwork:
    """A :class:`BuiltNetwork` of ``net_file`` (with the signal programmes and report of its
    build folder, when it is one) in the frame ``georef``."""
    folder, stem = net_file.parent, net_file.name.removesuffix(".net.xml")
    tls, fixed = folder / f"{stem}.tls.add.xml", folder / f"{stem}.fixed_time.add.xml"
    try:
        report = json.loads((folder / "build_report.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        report = {}
    return BuiltNetwork(net_file, tls if tls.is_file() else None, folder / f"{stem}.sumocfg",
                        report, georef, fixed if fixed.is_file() else None)


def user_build(scenario: Scenario, out: str | Path | None) -> Path | None:
    """The net of ``citysim-twin build`` in ``<out>/<site>/`` when a job should use it: the site
    has no lane polygons (the net does not depend on the frame it was built in, so any
    recording's frame is re-expressed on it), else None (the cache build in the fitted frame)."""
    if out is None or scenario.lanes_path is not None:
        return None
    return build_net_file(Path(out) / scenario.name, scenario.name)


def framed_on_file(scenario: Scenario, recording: RecordingRead | None,
                   net_file: Path) -> FramedNetwork:
    """The network ``net_file`` in its own frame, with the recording's (or scenario's)
    georeference re-expressed on it (:func:`georef_on_net`)."""
    if not net_file.is_file():
        raise UserInputError(f"{display_path(net_file)}: network file not found (--network)")
    base = recording.georef if recording is not None else scenario.georef
    georef, facts = georef_on_net(base, net_file, scenario.frame_size_px)
    source = (recording.georef_source if recording is not None else
              NET_PROJECTION if is_net_scenario(scenario) else SCENARIO_ESTIMATE)
    entry = georef.describe() | {"source": source, "network_frame": NET_PROJECTION} | facts
    return FramedNetwork(built_from_file(net_file, georef), entry)


def georef_from_entry(entry: dict) -> Georeference:
    """The :class:`Georeference` a report's ``georeference`` entry (``describe()``) states."""
    fits = {key: GeorefFit(int(f["points"]), float(f["rms_m"]), float(f["max_m"]))
            for key, f in ((k, entry.get(k)) for k in ("wgs84_fit", "pixel_scale_fit"))
            if isinstance(f, dict)}
    return Georeference(
        origin_lat=float(entry["origin_lat"]), origin_lon=float(entry["origin_lon"]),
        ft_per_px=float(entry["ft_per_px"]),
        rotation_rad=math.radians(90.0 - float(entry["image_x_bearing_deg"])),
        translation_m=(float(entry["translation_m"][0]), float(entry["translation_m"][1])),
        scale=float(entry["scale"]),
        net_offset=(float(entry["net_offset"][0]), float(entry["net_offset"][1])),
        approximate=bool(entry["approximate"]), fit=fits.get("wgs84_fit"),
        scale_fit=fits.get("pixel_scale_fit"))


def fitted_build(scenario: Scenario, folder: str | Path) -> FramedNetwork | None:
    """``scenario``'s own build in ``folder`` (``citysim-twin build SITE --data ...``) when it
    was made in a recording's fitted georeference: in that georeference (its report's), so that
    a job without a recording (export, cosim) uses the frame the net was built in; else None."""
    net_file = build_net_file(folder, scenario.name)
    if net_file is None or net_file.name != f"{scenario.name}.net.xml":
        return None
    try:
        entry = json.loads((Path(folder) / "build_report.json").read_text(encoding="utf-8"))[
            "georeference"]
        if entry.get("source") != FITTED:
            return None
        georef = georef_from_entry(entry)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    georef = georef.with_net_offset(read_location(net_file).net_offset)
    log.info("using the build in %s, in the fitted georeference it was built in",
             display_path(net_file.parent))
    return FramedNetwork(built_from_file(net_file, georef), georef.describe() | {
        "source": FITTED, "network_frame": "fitted", "network": str(net_file),
        "note": "the build's own georeference (build_report.json)"})


def stale_reasons(scenario: Scenario, recording: RecordingRead | None,
                  folder: Path) -> list[str]:
    """Why the build of ``scenario`` in ``folder`` (``citysim-twin build``) is not what a build
    for ``recording`` would be now: an input file changed or another one used (lanes, OSM,
    scenario), a signal log that is not the recording's own (else the site's), another frame
    than the recording's fitted georeference (beyond :data:`FRAME_TOLERANCE_M`), other build
    code. Empty: up to date."""
    try:
        prov = json.loads((folder / "provenance.json").read_text(encoding="utf-8"))
        made = dict(prov.get("inputs", {}))
    except (OSError, ValueError, AttributeError):
        return ["it has no readable provenance.json"]
    reasons = []
    now = site_inputs(scenario).files(scenario.path)
    for key, path in sorted(now.items()):
        if key == "signal_log":
            continue
        was = made.get(key) or {}
        if not was:
            reasons.append(f"it was built without the site's {key} {display_path(path)}")
        elif Path(str(was.get("path"))).resolve() != path.resolve():
            reasons.append(f"its {key} is {was.get('path')}, the site's is {display_path(path)}")
        elif was.get("sha256") != sha256_file(path):
            reasons.append(f"the {key} {display_path(path)} changed since the build")
    reasons += _signal_log_reasons(scenario, recording, made.get("signal_log"),
                                   now.get("signal_log"))
    if recording is not None:
        override, _ = network_georef(scenario, recording)
        entry = _report_georef(folder)
        have = georef_from_entry(entry) if entry and entry.get("source") == FITTED else None
        want = override or scenario.georef
        diff = frame_difference_m(want, have or scenario.georef, scenario.frame_size_px)
        if diff > FRAME_TOLERANCE_M:
            reasons.append(f"it was built in another frame than the recording's "
                           f"{recording.georef_source} georeference (up to {diff:.2f} m apart)")
    if prov.get("versions", {}).get("build_code_sha256") != code_hash():
        reasons.append("it was built by another version of the build code")
    return reasons


def _signal_log_reasons(scenario: Scenario, recording: RecordingRead | None,
                        was: dict | None, site_log: Path | None) -> list[str]:
    """The reason (at most one) the build's signal log is not the one a build would use: the
    recording's own segment logs when it has any, else the site's log."""
    was = was or {}
    used = Path(str(was["path"])) if was.get("path") else None
    if used is not None and used.is_file() and sha256_file(used) != was.get("sha256"):
        return [f"its signal log {display_path(used)} changed since the build"]
    own = [s.path for s in read_segment_logs(recording.path, scenario, recording.tracks)
           if s is not None] if recording is not None else []
    if own:
        ok = used is not None and (used.resolve() in {p.resolve() for p in own} or any(
            used.name.startswith(f"{p.stem}-merged-") for p in own))
        if not ok:
            return [f"its signal log is {display_path(used) if used else 'none'}, not the "
                    f"recording's own ({', '.join(p.name for p in own)})"]
        return []
    if site_log is not None and (used is None or sha256_file(site_log) != was.get("sha256")):
        return [f"its signal log is {display_path(used) if used else 'none'}, the site's is "
                f"{display_path(site_log)}"]
    return []


def _report_georef(folder: Path) -> dict | None:
    try:
        entry = json.loads((folder / "build_report.json").read_text(encoding="utf-8"))[
            "georeference"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return entry if isinstance(entry, dict) else None


def existing_build(scenario: Scenario, recording: RecordingRead | None,
                   folder: Path) -> FramedNetwork:
    """The build of ``scenario`` the user made in ``folder`` (``--network FOLDER``), used as it
    is — never rebuilt there — in the frame it was built in (its fitted georeference, else the
    scenario's); when it is stale (:func:`stale_reasons`) a warning says why and how to
    refresh it, and the entry lists the reasons under ``stale``."""
    reasons = stale_reasons(scenario, recording, folder)
    if reasons:
        log.warning("%s: the build of %s is used as it is (not rebuilt over), though %s; to "
                    "refresh it, run `citysim-twin build %s --data ... --out ...` again",
                    display_path(folder), scenario.name, "; ".join(reasons), scenario.name)
    framed = fitted_build(scenario, folder)
    if framed is None:
        built = load_built(folder, scenario)
        base = recording.georef if recording is not None else scenario.georef
        framed = FramedNetwork(built, base.with_net_offset(built.georef.net_offset).describe()
                               | {"source": recording.georef_source if recording is not None
                                  else SCENARIO_ESTIMATE, "network_frame": "scenario",
                                  "network": str(built.net_file)})
    return FramedNetwork(framed.built, framed.entry | {"user_build": True, "stale": reasons})


def job_network(scenario: Scenario, recording: RecordingRead | None = None, *,
                network: str | Path | None = None, out: str | Path | None = None
                ) -> FramedNetwork:
    """The network a job on ``scenario`` (and ``recording``) runs on, in a frame that fits it.

    ``network``: a ``.net.xml`` (any built net), a folder holding a build (``citysim-twin build``
    output, used as it is: a build of this very site is never rebuilt there, a stale one is
    said, :func:`existing_build`), or a folder to build the site's network in. Without it: the
    user's own build in ``<out>/<site>/`` (:func:`user_build`; for a job without a recording
    also a build of the site in a fitted georeference, :func:`fitted_build`), else the cache
    build (:func:`network_for`). On a given or user-built net the frame is the net's own projection
    and offset; on a build in a fitted georeference, that georeference.
    """
    if network is not None:
        path = Path(network)
        if path.is_file():
            return framed_on_file(scenario, recording, path)
        if path.name.endswith(".xml"):
            raise UserInputError(f"{display_path(path)}: network file not found (--network)")
        built = build_net_file(path) if path.is_dir() else None
        own = built is not None and built.name == f"{scenario.name}.net.xml"
        if built is not None and not (own and scenario.lanes_path is not None):
            return framed_on_file(scenario, recording, built)
        if built is not None:  # the user's build of this site: used as it is, never rebuilt
            return existing_build(scenario, recording, path)
        return network_for(scenario, recording, path)  # build the site's net there
    mine = user_build(scenario, out)
    if mine is not None:
        log.info("using the build in %s", display_path(mine.parent))
        return framed_on_file(scenario, recording, mine)
    fitted = (fitted_build(scenario, Path(out) / scenario.name)
              if recording is None and out is not None else None)
    return fitted if fitted is not None else network_for(scenario, recording)
