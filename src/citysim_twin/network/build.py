"""The network build, as a recipe: import → refine lanes → signals → check → report.

:func:`ensure_network` is what other parts call: it builds a site's network into the per-user
cache (or ``out_dir``) and reuses an up-to-date cached build (keyed on the input hashes).
:func:`build_site` always builds; :func:`build_osm_extract` builds a plain network for any OSM
extract. Outputs are written into a temporary folder that replaces the target only when the
whole build succeeded (nothing half-written).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from dataclasses import dataclass, replace
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

import numpy as np

from citysim_twin import __version__
from citysim_twin.errors import UserInputError, display_path
from citysim_twin.fileio import sha256_bytes, sha256_file, staged_outputs, write_json
from citysim_twin.geo import Georeference, tmerc_proj4
from citysim_twin.io.signals import (
    SignalSource,
    detect_signal_format,
    normalise_format,
    read_signals,
)
from citysim_twin.network import netconvert as nc
from citysim_twin.network.netxml import read_net
from citysim_twin.network.osm_compare import JOIN_OUTPUT, OsmFidelity
from citysim_twin.network.osm_input import (
    OsmScan,
    check_drivable,
    scan_osm,
)
from citysim_twin.network.polygon_net import plain_from_polygons
from citysim_twin.network.reconstruction import replace_reconstruction
from citysim_twin.network.refine import LaneEvidence, polygon_map_shift, refine_network
from citysim_twin.network.signal_plan import find_cycles, log_figures, representative_plan
from citysim_twin.network.tls import (
    FIXED_PROGRAM_ID,
    LOG_PROGRAM_ID,
    LinkMapping,
    actuated_additional_xml,
    approach_lanes,
    event_bounds_ms,
    fixed_time_additional_xml,
    log_phases,
    site_link_mapping,
    tls_additional_xml,
)
from citysim_twin.network.tls_check import check_in_subprocess
from citysim_twin.network.track_net import TrackNetwork
from citysim_twin.paths import cache_dir
from citysim_twin.scenario import Scenario, SignalFormat, load_scenario

log = logging.getLogger(__name__)

BUILD_FORMAT = 2
"""Bumped when the build's outputs change meaning (invalidates cached builds)."""
MODEL_STEP_S = 0.1
"""Step of the second signal check (model runs, replay every 3 frames) [s]."""
MAP_SHIFT_WARN_M = 3.0
"""A user's OSM extract whose lanes lie further than this from the lane polygons (in the
build's georeference) gets a warning [m]: the map or the georeference is off."""


@dataclass(frozen=True)
class BuiltNetwork:
    """A built network: files, report (``build_report.json`` content) and georeference."""

    net_file: Path
    tls_file: Path | None
    sumocfg: Path
    report: dict
    georef: Georeference
    fixed_time_file: Path | None = None

    @property
    def folder(self) -> Path:
        return self.net_file.parent


# ---- inputs --------------------------------------------------------------------------------
@dataclass(frozen=True)
class BuildInputs:
    """Resolved inputs of a site build."""

    site: str
    osm: Path | None
    signal_log: Path | None
    lanes: Path | None
    settings: dict

    def files(self, scenario_path: Path | None) -> dict[str, Path]:
        """The input files by role (roles without a file left out)."""
        files = {"osm": self.osm, "signal_log": self.signal_log, "lanes": self.lanes,
                 "scenario": scenario_path}
        return {k: p for k, p in sorted(files.items()) if p is not None}

    def hashes(self, scenario_path: Path | None) -> dict[str, str]:
        return {k: sha256_file(p) for k, p in self.files(scenario_path).items()}


def site_inputs(scenario: Scenario, osm: str | Path | None = None,
                signal_log: str | Path | None = None) -> BuildInputs:
    """Inputs of a site from its scenario ``[build]`` section, overridable by the caller."""
    settings = scenario.section("build")
    osm_path = Path(osm) if osm else (scenario.resolve(settings["osm"]) if "osm" in settings
                                      else None)
    if osm_path is not None:
        check_osm_path(osm_path)
    log_path = Path(signal_log) if signal_log else (
        scenario.resolve(settings["signal_log"]) if "signal_log" in settings else None)
    if log_path is not None and not log_path.is_file():
        raise UserInputError(f"{display_path(log_path)}: signal log not found")
    return BuildInputs(scenario.name, osm_path, log_path, scenario.lanes_path, settings)


def check_osm_path(path: Path) -> None:
    """Refuse what netconvert cannot read, with a clear message."""
    name = path.name.lower()
    if name.endswith(".pbf"):
        raise UserInputError(
            f"{display_path(path)}: .osm.pbf is not supported (netconvert reads XML only); "
            "convert it first, e.g. `osmium cat FILE.osm.pbf -o FILE.osm`")
    if not name.endswith((".osm", ".osm.gz", ".osm.bz2", ".xml")):
        raise UserInputError(f"{display_path(path)}: expected an .osm, .osm.gz or .osm.bz2 file")
    if not path.is_file():
        raise UserInputError(f"{display_path(path)}: OSM file not found")


def plain_osm_copy(path: Path, work: Path) -> Path:
    """The extract as plain .osm XML in ``work`` (decompressing .gz/.bz2, bounded and checked
    by :func:`scan_osm`)."""
    target = work / "input.osm"
    scan_osm(path, target)
    return target


def read_osm_extract(path: Path, work: Path) -> tuple[Path, OsmScan]:
    """The extract checked (:func:`scan_osm`, :func:`check_drivable`) and copied as plain XML
    into ``work``: (the copy, what the scan found)."""
    target = work / "input.osm"
    scan = scan_osm(path, target)
    check_drivable(scan, display_path(path))
    return target, scan


def osm_extent(path: Path) -> tuple[float, float, float, float]:
    """(min lon, min lat, max lon, max lat) of the nodes of an .osm file [deg]."""
    return scan_osm(path).extent


def check_covers_site(extent, scenario: Scenario, source: str) -> None:
    """Raise unless the extract's extent contains the whole drone frame of the site."""
    w, h = scenario.frame_size_px
    X = np.array([0, w, w, 0], float)
    Y = np.array([0, 0, h, h], float)
    lon, lat = scenario.georef.site_to_wgs84(*scenario.georef.px_to_site(X, Y))
    inside = (lon >= extent[0]) & (lon <= extent[2]) & (lat >= extent[1]) & (lat <= extent[3])
    if not inside.all():
        raise UserInputError(
            f"{source}: the OSM extract (lon {extent[0]:.5f}..{extent[2]:.5f}, lat "
            f"{extent[1]:.5f}..{extent[3]:.5f}) does not cover the drone frame of "
            f"{scenario.name} (lon {lon.min():.5f}..{lon.max():.5f}, lat "
            f"{lat.min():.5f}..{lat.max():.5f})")


# ---- steps ---------------------------------------------------------------------------------
def import_osm(osm_plain: Path, proj4: str, out_net: Path, extra: list[str], *,
               source: str | None = None) -> list[str]:
    """netconvert OSM import with the project's options; returns the full option list.
    ``source`` names the user's file in errors (default the plain copy's path)."""
    options = ["--osm-files", osm_plain.name, "--proj", proj4, *nc.OSM_IMPORT_OPTIONS, *extra,
               "--output-file", out_net.name]
    nc.run_netconvert(options, cwd=out_net.parent, what=source or display_path(osm_plain))
    nc.make_deterministic(out_net)
    return options


def write_sumocfg(path: Path, net: Path, additional: list[Path]) -> None:
    lines = ["<configuration>", "    <input>",
             f'        <net-file value="{net.name}"/>']
    if additional:
        lines.append(f'        <additional-files value="{",".join(a.name for a in additional)}"/>')
    lines += ["    </input>", "</configuration>", ""]
    path.write_text("\n".join(lines), encoding="utf-8")


def read_signal_source(scenario: Scenario, inputs: BuildInputs, signal_format: str | None,
                       mapping: LinkMapping | None = None) -> SignalSource | None:
    """The build's signal input read and checked; ``None`` when there is none, or when it is a
    SUMO tlLogic and no link ``mapping`` is known yet (it is read against the net's links)."""
    if inputs.signal_log is None:
        return None
    fmt = scenario.signal_format or SignalFormat()
    kind = normalise_format(signal_format) or detect_signal_format(inputs.signal_log)
    if kind == "sumo" and mapping is None:
        return None
    return read_signals(inputs.signal_log, fmt, fps=scenario.fps, format_name=kind,
                        movement_of_link=mapping.movement_of_link if mapping else None,
                        tls_id=mapping.tls_id if mapping else None)


def _signals(net_path: Path, work: Path, site: str, scenario: Scenario, inputs: BuildInputs,
             georef: Georeference, report: dict, signal_format: str | None = None,
             source: SignalSource | None = None) -> tuple[Path | None, Path | None]:
    """tlLogic from the signal log (any format, ``signal_format`` or recognised; ``source`` when
    already read), fixed-time and actuated programs, replay check, quality figures. Returns
    (tls, fixed) files."""
    if inputs.signal_log is None:
        return None, None
    fmt = scenario.signal_format or SignalFormat()
    net = read_net(net_path)
    mapping = site_link_mapping(net, tuple(fmt.movements), scenario, georef, inputs.settings)
    source = source or read_signal_source(scenario, inputs, signal_format, mapping)
    assert source is not None  # there is a signal log and a mapping
    slog = source.log
    text, facts = tls_additional_xml(slog, mapping, f"{site} signal log {inputs.signal_log.name}")
    tls_file = work / f"{site}.tls.add.xml"
    tls_file.write_text(text, encoding="utf-8")
    plan = representative_plan(slog)
    fixed_file = work / f"{site}.fixed_time.add.xml"
    fixed_file.write_text(fixed_time_additional_xml(plan, mapping, site), encoding="utf-8")
    actuated_text, actuated = actuated_additional_xml(plan, mapping, site,
                                                      approach_lanes(net, mapping.tls_id))
    actuated_file = work / f"{site}.actuated.add.xml"
    actuated_file.write_text(actuated_text, encoding="utf-8")
    states = [s for s, _ in log_phases(slog, mapping)]
    bounds = event_bounds_ms(slog)
    check = check_in_subprocess(net_path, tls_file, states, bounds, mapping.tls_id,
                                1.0 / scenario.fps)
    check_model = check_in_subprocess(net_path, tls_file, states, bounds, mapping.tls_id,
                                      MODEL_STEP_S)
    report["signal_check_model_step"] = check_model
    report["signal_mismatch_steps"] = check["mismatch_steps"]
    report["signal_check"] = check
    report["signal_mapping"] = mapping.describe()
    report["signal_program"] = facts | {"log": slog.describe()}
    report["fixed_time_plan"] = plan.describe()
    report["signal_source"] = source.signal_source
    report["signal_input"] = source.describe()
    timing = f"{source.signal_source} {'plan' if source.is_plan else 'log'} {inputs.signal_log.name}"
    report["signal_programs"] = {
        "replay": {"program_id": LOG_PROGRAM_ID, "file": tls_file.name, "timing_from": timing,
                   "used_by": "the sumocfg and replays (a recording's own log per segment)"},
        "fixed_time": {"program_id": FIXED_PROGRAM_ID, "file": fixed_file.name,
                       "timing_from": f"median of {plan.cycles_used} cycles of the {timing}",
                       "used_by": "model runs that load it"},
        "actuated": actuated | {"file": actuated_file.name,
                                "timing_from": f"observed distributions in the {timing}",
                                "used_by": "model-driven what-if runs that load it"}}
    report["signal_quality"] = {
        "log": log_figures(slog, find_cycles(slog)), "fixed_time": plan.figures(),
        "actuated": {"cycle_s": {"min": actuated["min_cycle_s"], "max": actuated["max_cycle_s"]},
                     "green_s": actuated["green_s"], "lost_time_s": plan.lost_time_s()}}
    return tls_file, fixed_file


def _refine(net_path: Path, work: Path, site: str, scenario: Scenario, inputs: BuildInputs,
            georef: Georeference, report: dict, evidence: LaneEvidence | None = None) -> Path:
    """Lane refinement (match polygons, patch, re-run netconvert); returns the final net."""
    return refine_network(net_path, work, site, scenario, inputs.settings, georef, report,
                          evidence)


def with_georeference(scenario: Scenario, georef: Georeference | None) -> Scenario:
    """``scenario`` whose georeference is ``georef`` (e.g. one fitted to a recording), net offset
    cleared (the net sets it); ``scenario`` itself when ``georef`` is None."""
    if georef is None:
        return scenario
    return replace(scenario, georef=georef.with_net_offset((0.0, 0.0)))


def georef_key(georef: Georeference) -> str:
    """Hash of a georeference's transform (without its net offset, which the net decides)."""
    blob = json.dumps(georef.with_net_offset((0.0, 0.0)).describe(), sort_keys=True, default=str)
    return sha256_bytes(blob.encode())


def build_site(scenario: Scenario, out_dir: str | Path, *, osm: str | Path | None = None,
               signal_log: str | Path | None = None,
               georef: Georeference | None = None,
               signal_format: str | None = None,
               tracks: TrackNetwork | None = None,
               driving_side: str | None = None,
               lane_evidence: LaneEvidence | None = None,
               signal_source: SignalSource | None = None) -> BuiltNetwork:
    """Build ``scenario``'s network into ``out_dir`` (the folder that receives the files).

    ``tracks``: without an OSM extract, the network is laid from the lane polygons and the
    movements in these tracks (:class:`~citysim_twin.network.track_net.TrackNetwork`) instead;
    with one, the polygons refine it as usual; either way the report gets the movement check.

    ``georef`` overrides the scenario's georeference (lane polygons px → metres, site → local)
    with the one fitted to a recording: ``build_report.json`` then says ``"source": "fitted"``
    under ``georeference`` (else ``"scenario estimate"``), and the build key includes it. The
    site's reconstruction (drawn from the polygons with the scenario's estimate, so tied to the
    pixels) is then re-placed into that frame (:func:`~citysim_twin.network.reconstruction.\
replace_reconstruction`); a user's ``osm`` extract is tied to the Earth and never moved, only
    its distance from the polygons measured (``georeference.map``, a warning beyond
    :data:`MAP_SHIFT_WARN_M`).
    ``signal_format`` names the signal file's format (else it is recognised from the file).
    ``driving_side`` ("left"/"right") overrides the side found from the location (OSM builds).
    ``lane_evidence``: a recording whose vehicles show the lanes of wide polygons (default the
    site's bundled sample; see :func:`~citysim_twin.network.refine.site_lane_evidence`).
    ``signal_source``: ``signal_log`` already read (e.g. a recording's segment log on its
    segment's clock, with notes for the report).
    """
    t0 = time.perf_counter()
    override = georef
    estimate = scenario.georef  # the frame the site's reconstruction was drawn in
    scenario = with_georeference(scenario, georef)
    inputs = site_inputs(scenario, osm, signal_log)
    signals = signal_source or read_signal_source(scenario, inputs, signal_format)  # fail early
    out_dir = Path(out_dir)
    site = scenario.name
    reconstruction = bool(inputs.settings.get("reconstruction")) and osm is None
    report: dict = {"site": site, "reconstruction": reconstruction}
    source = "fitted" if override is not None else "scenario estimate"
    placement: dict = {"kind": "none"}
    with staged_outputs(out_dir) as work:
        stage = work / "build"
        stage.mkdir()
        georef = scenario.georef
        options: list[str] = []
        extra = [str(o) for o in inputs.settings.get("netconvert_options", [])]
        fidelity = None
        if inputs.osm is not None:
            plain, scan = read_osm_extract(inputs.osm, stage)
            placement = {"kind": "reconstruction" if reconstruction else "osm extract",
                         "file": display_path(inputs.osm), "replaced": False}
            if reconstruction and override is not None:
                placement |= replace_reconstruction(plain, estimate, scenario.georef,
                                                    scenario.frame_size_px) | {
                    "drawn_in": "scenario estimate", "placed_in": source}
                log.info("%s: the reconstruction is re-placed from the scenario's estimate into "
                         "the %s georeference (moved up to %.2f m in the drone frame, %.2f m "
                         "at the far ends)", site, source, placement["shift_in_frame_max_m"],
                         placement["shift_max_m"])
                scan = scan_osm(plain)
            check_covers_site(scan.extent, scenario, display_path(inputs.osm))
            fidelity = OsmFidelity.prepare(plain, scan, stage, driving_side,
                                           what=display_path(inputs.osm))
            imported = stage / f"{site}.imported.net.xml"
            options = import_osm(plain, georef.proj4, imported,
                                 [*extra, *nc.SITE_IMPORT_OPTIONS, *fidelity.import_options()],
                                 source=display_path(inputs.osm))
            plain.unlink()
        elif tracks is not None:
            imported, options = tracks.build(scenario, stage, extra, report)
        elif scenario.kind != "freeway":
            raise UserInputError(
                f"{site} has no OSM extract or reconstruction ([build] osm in {scenario.path}); "
                "build it from a real extract covering the site: citysim-twin build "
                f"{site} --osm FILE.osm")
        else:
            imported, options = plain_from_polygons(scenario, stage, extra)
        georef = georef.with_net_offset(read_net(imported).net_offset)
        if placement["kind"] == "osm extract":
            placement |= _extract_shift(scenario, inputs, imported, georef, source)
        net_path = work / f"{site}.net.xml"
        final = _refine(imported, stage, site, scenario, inputs, georef, report, lane_evidence)
        shutil.copyfile(final, net_path)
        net = read_net(net_path)
        georef = georef.with_net_offset(net.net_offset)
        if tracks is not None:
            tracks.check(net_path, scenario, georef, report)
        tls_file, fixed_file = _signals(net_path, work, site, scenario, inputs, georef, report,
                                        signal_format, signals)
        sumocfg = work / f"{site}.sumocfg"
        write_sumocfg(sumocfg, net_path, [tls_file] if tls_file else [])
        report.update(edges=net.edges, junctions=net.junctions, tls=len(net.tls_ids))
        if fidelity is not None:
            report.update(fidelity.report(net_path, stage / JOIN_OUTPUT, options))
        report.setdefault("signal_mismatch_steps", None)
        report["georeference"] = georef.describe() | {"source": source, "map": placement}
        report["seconds"] = round(time.perf_counter() - t0, 3)
        write_json(work / "build_report.json", report)
        write_json(work / "provenance.json", _provenance(scenario, inputs, options, override) | {
            "intermediate_files": {p.name: sha256_file(p) for p in sorted(stage.iterdir())}}
            | ({"from_tracks": True} if tracks is not None else {}))
    final_dir = out_dir
    return BuiltNetwork(
        net_file=final_dir / net_path.name,
        tls_file=final_dir / tls_file.name if tls_file else None,
        sumocfg=final_dir / sumocfg.name,
        report=report,
        georef=georef,
        fixed_time_file=final_dir / fixed_file.name if fixed_file else None,
    )


def _extract_shift(scenario: Scenario, inputs: BuildInputs, imported: Path,
                   georef: Georeference, source: str) -> dict:
    """How far a user's OSM extract (``imported``, never moved) lies from the lane polygons in
    the build's georeference (:func:`~citysim_twin.network.refine.map_shift`); a warning beyond
    :data:`MAP_SHIFT_WARN_M`."""
    shift = polygon_map_shift(scenario, inputs.settings, imported, georef)
    if shift is None:
        return {}
    if shift["distance_m"] is None:
        log.warning(
            "%s: in the %s georeference the OSM extract's lanes cover %.0f%% of the lane "
            "polygons at best (shifted up to %.0f m): the map does not show the recorded site "
            "there, or the georeference is off", display_path(inputs.osm or imported), source,
            100 * shift["covered_moved"], shift["search_m"])
    elif shift["distance_m"] > MAP_SHIFT_WARN_M:
        log.warning(
            "%s: in the %s georeference the lane polygons lie %.1f m (east %+.1f, north %+.1f "
            "m) off the OSM extract's lanes: either the map or the georeference is off (the "
            "extract is not moved; the refinement lays the lanes on the polygons)",
            display_path(inputs.osm or imported), source, shift["distance_m"], *shift["shift_m"])
    return {"polygon_shift": shift}


def _provenance(scenario: Scenario, inputs: BuildInputs, options: list[str],
                georef: Georeference | None = None) -> dict:
    return {
        "site": scenario.name,
        "build_key": build_key(scenario, inputs, georef),
        "inputs": {k: {"path": str(p), "sha256": sha256_file(p)}
                   for k, p in inputs.files(scenario.path).items()},
        "versions": {"citysim_twin": __version__, "netconvert": nc.sumo_version(),
                     "build_format": BUILD_FORMAT, "build_code_sha256": code_hash(),
                     **_library_versions()},
        "netconvert_options": options,
        "settings": inputs.settings,
        "georeference": scenario.georef.describe() | {"note": scenario.georef_note},
    }


def code_hash() -> str:
    """Hash of the source a build's outputs depend on (this package with its signal check and
    its data tables, the signal-log and lane readers, the georeference), so that a cached build
    made by older code is not reused."""
    here = Path(__file__).resolve().parent
    package = here.parent
    files = (sorted(here.glob("*.py")) + sorted((here / "data").glob("*.json"))
             + sorted((package / "io" / "signals").glob("*.py"))
             + [package / "io" / "lanes.py", package / "geo.py"])
    return sha256_bytes(b"".join(f.read_bytes() for f in files if f.is_file()))


def _library_versions() -> dict[str, str]:
    out = {}
    for name in ("numpy", "shapely", "pyproj", "lxml", "sumolib", "libsumo"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            out[name] = "not installed"
    return out


def build_key(scenario: Scenario, inputs: BuildInputs, georef: Georeference | None = None) -> str:
    """Hash of everything a build depends on (input bytes, code, versions, settings and, when
    the scenario's is overridden, the georeference)."""
    parts = {"hashes": inputs.hashes(scenario.path), "version": __version__,
             "format": BUILD_FORMAT, "code": code_hash(), "sumo": nc.sumo_version(),
             "settings": inputs.settings}
    if georef is not None:
        parts["georeference"] = georef_key(georef)
    blob = json.dumps(parts, sort_keys=True, default=str)
    return sha256_bytes(blob.encode())


def load_built(folder: Path, scenario: Scenario) -> BuiltNetwork:
    """A previously built folder as a :class:`BuiltNetwork`."""
    report = json.loads((folder / "build_report.json").read_text(encoding="utf-8"))
    net = folder / f"{scenario.name}.net.xml"
    tls = folder / f"{scenario.name}.tls.add.xml"
    fixed = folder / f"{scenario.name}.fixed_time.add.xml"
    georef = scenario.georef.with_net_offset(read_net(net).net_offset)
    return BuiltNetwork(net, tls if tls.is_file() else None, folder / f"{scenario.name}.sumocfg",
                        report, georef, fixed if fixed.is_file() else None)


def ensure_network(scenario: Scenario | str, out_dir: str | Path | None = None, *,
                   georef: Georeference | None = None) -> BuiltNetwork:
    """The site's built network: reuse an up-to-date build in the cache, else build it.

    ``out_dir`` None → ``<cache>/networks/<site>/`` (with ``georef``:
    ``<cache>/networks/<site>@<georef hash>/``); otherwise that folder (rebuilt unless its
    provenance shows the same inputs). ``georef`` overrides the scenario's georeference (see
    :func:`build_site`) and is part of the build key.
    """
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    if out_dir is not None:
        folder = Path(out_dir)
    elif georef is None:
        folder = cache_dir() / "networks" / scenario.name
    else:
        folder = cache_dir() / "networks" / f"{scenario.name}@{georef_key(georef)[:12]}"
    key = build_key(scenario, site_inputs(scenario), georef)
    framed = with_georeference(scenario, georef)
    if out_dir is not None and _from_tracks(folder):
        log.info("using the network built from tracks in %s", folder)
        return load_built(folder, framed)
    if _is_current(folder, key):
        log.debug("reusing the network build in %s", folder)
        return load_built(folder, framed)
    log.info("building the %s network into %s", scenario.name, folder)
    try:  # the scenario's own georeference: the frame its reconstruction was drawn in
        return build_site(scenario, folder, georef=georef)
    except OSError:
        # another process may have put the same build in place while this one was building
        if _is_current(folder, key):
            return load_built(folder, framed)
        raise


def _from_tracks(folder: Path) -> bool:
    """Whether ``folder`` holds a finished ``build --from-tracks`` (reused as it is: its
    inputs are a recording, not the scenario's)."""
    try:
        prov = json.loads((folder / "provenance.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return prov.get("from_tracks") is True and (folder / "build_report.json").is_file()


def _is_current(folder: Path, key: str) -> bool:
    """Whether ``folder`` holds a finished build with this build key."""
    try:
        prov = json.loads((folder / "provenance.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    return prov.get("build_key") == key and (folder / "build_report.json").is_file()


def build_osm_extract(osm: str | Path, name: str, out_dir: str | Path, *,
                      driving_side: str | None = None) -> dict:
    """Plain network (no CitySim data) for any OSM extract; local tmerc at the extract centre;
    driving side from the location unless ``driving_side`` ("left"/"right") says.

    Returns the report (also written as ``build_report.json``), with the fidelity keys of
    :class:`~citysim_twin.network.osm_compare.OsmFidelity`."""
    t0 = time.perf_counter()
    osm = Path(osm)
    check_osm_path(osm)
    with staged_outputs(out_dir) as work:
        plain, scan = read_osm_extract(osm, work)
        lon0, lat0, lon1, lat1 = scan.extent
        proj4 = tmerc_proj4(0.5 * (lat0 + lat1), 0.5 * (lon0 + lon1))
        net_path = work / f"{name}.net.xml"
        fidelity = OsmFidelity.prepare(plain, scan, work, driving_side, what=display_path(osm))
        options = import_osm(plain, proj4, net_path, fidelity.import_options(),
                             source=display_path(osm))
        plain.unlink()
        net = read_net(net_path)
        write_sumocfg(work / f"{name}.sumocfg", net_path, [])
        report = {"name": name, "edges": net.edges, "junctions": net.junctions,
                  "tls": len(net.tls_ids), "proj4": proj4, "net_offset": list(net.net_offset)}
        report |= fidelity.report(net_path, work / JOIN_OUTPUT, options)
        (work / JOIN_OUTPUT).unlink()
        report["seconds"] = round(time.perf_counter() - t0, 3)
        write_json(work / "build_report.json", report)
        write_json(work / "provenance.json", {
            "inputs": {"osm": {"path": str(osm), "sha256": sha256_file(osm)}},
            "versions": {"citysim_twin": __version__, "netconvert": nc.sumo_version()},
            "netconvert_options": options})
    return report

