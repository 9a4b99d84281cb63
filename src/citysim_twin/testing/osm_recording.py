"""A SYNTHETIC CitySim-format recording of a place the package does not ship, made on an OSM extract.

For end-to-end tests of "a site a user brings": the plain network of the extract (the same
netconvert import ``citysim-twin build --osm FILE --name NAME`` runs, but projected on a local
transverse Mercator centred on the extract's busiest junction), SUMO traffic on it through
libsumo (:func:`citysim_twin.synth.synthesize`, turning volumes on the junction's legs) and the
official CitySim columns with Lat/Lon and measurement noise (:mod:`citysim_twin.io.citysim_writer`),
seen by a drone frame that is rotated against north and not centred on the junction. The
recording has no lane polygons (``laneId`` −1) and no signal log, like a user's own conversion.

The generator's own georeference (``truth``) is returned for the test to compare with what the
package recovers from the data; the user-side folder holds only ``Trajectories/`` and
``SYNTHETIC.md``.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path

import sumolib

from citysim_twin.geo import Georeference, tmerc_proj4
from citysim_twin.network import BuiltNetwork, build_osm_extract
from citysim_twin.network.build import import_osm, read_osm_extract, write_sumocfg
from citysim_twin.network.netxml import read_net
from citysim_twin.scenario import Scenario, parse_scenario
from citysim_twin.synth.synthesize import synthesize

DEFAULT_VOLUMES: dict[str, dict[str, float]] = {
    "N": {"left": 60.0, "through": 420.0, "right": 60.0},
    "S": {"left": 60.0, "through": 420.0, "right": 60.0},
    "E": {"left": 50.0, "through": 380.0, "right": 50.0},
    "W": {"left": 50.0, "through": 380.0, "right": 50.0},
}
"""Turning volumes [veh/h] per approach (side vehicles arrive FROM)."""


@dataclass(frozen=True)
class OsmRecordingSpec:
    """What to generate: the drone frame (size [px], scale [px/m], bearing of image +X [deg],
    offset of the frame centre from the junction east/north [m]), minutes, seed, volumes."""

    name: str = "tempe_split"
    paper_name: str = "Tempe Split"
    frame_size_px: tuple[int, int] = (3840, 2160)
    px_per_m: float = 12.5
    image_x_bearing_deg: float = 78.0
    centre_offset_m: tuple[float, float] = (12.0, -6.0)
    minutes: float = 3.0
    warmup_s: float = 90.0
    seed: int = 7
    volumes: dict[str, dict[str, float]] = field(default_factory=lambda: DEFAULT_VOLUMES)


@dataclass(frozen=True)
class OsmRecording:
    """The generated recording: the user's ``folder`` (Trajectories/ + SYNTHETIC.md), the
    generator's georeference ``truth``, ground-truth folder and ``metadata`` of the run."""

    folder: Path
    truth: Georeference
    junction_lonlat: tuple[float, float]
    ground_truth: Path
    metadata: dict


def busiest_junction(net_file: Path) -> tuple[float, float]:
    """(lon, lat) [deg] of the non-dead-end node with the most incoming + outgoing edges
    (ties: a traffic light first, then the id)."""
    net = sumolib.net.readNet(str(net_file))
    nodes = [n for n in net.getNodes() if n.getType() != "dead_end"]
    best = max(nodes, key=lambda n: (len(n.getIncoming()) + len(n.getOutgoing()),
                                     n.getType() == "traffic_light", n.getID()))
    lon, lat = net.convertXY2LonLat(*best.getCoord())
    return float(lon), float(lat)


def _scenario_toml(spec: OsmRecordingSpec, lon: float, lat: float) -> str:
    """The generator's own scenario (true georeference, demand); never given to the user."""
    w, h = spec.frame_size_px
    vols = "\n".join(
        f"{side} = {{ " + ", ".join(f"{m} = {q:g}" for m, q in sorted(moves.items())) + " }"
        for side, moves in sorted(spec.volumes.items()))
    return f"""# SYNTHETIC generator scenario (citysim_twin.testing.osm_recording): the true frame
[site]
name = "{spec.name}"
paper_name = "{spec.paper_name}"
repo_name = "{spec.paper_name.replace(' ', '')}"
kind = "intersection"

[frame]
width_px = {w}
height_px = {h}
fps = 30

[scale]
px_per_m = {spec.px_per_m!r}
known = true

[georeference]
approximate = false
origin_lat = {lat!r}
origin_lon = {lon!r}
image_x_bearing_deg = {spec.image_x_bearing_deg!r}
note = "SYNTHETIC: the generator's true frame"

[synthesize]
seed = {spec.seed}
minutes = {spec.minutes!r}
warmup_s = {spec.warmup_s!r}
segment_minutes = {spec.minutes!r}

[synthesize.volumes]
{vols}
"""


def _truth(scenario: Scenario, spec: OsmRecordingSpec) -> Georeference:
    """The scenario's georeference with the frame centre moved ``centre_offset_m`` from the
    junction (the local origin): the drone was not centred on it."""
    g = scenario.georef
    de, dn = spec.centre_offset_m
    return Georeference(
        origin_lat=g.origin_lat, origin_lon=g.origin_lon, ft_per_px=g.ft_per_px,
        rotation_rad=g.rotation_rad,
        translation_m=(g.translation_m[0] + de, g.translation_m[1] + dn),
        approximate=False,
    )


def write_osm_recording(osm: str | Path, folder: str | Path,
                        spec: OsmRecordingSpec = OsmRecordingSpec()) -> OsmRecording:
    """Generate the SYNTHETIC recording of ``osm`` into ``folder`` (created; must not exist or
    be empty). Returns where it is and the generator's true georeference."""
    osm, folder = Path(osm), Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="osm-recording-") as tmp:
        work = Path(tmp)
        build_osm_extract(osm, spec.name, work / "plain")
        lon, lat = busiest_junction(work / "plain" / f"{spec.name}.net.xml")
        net_dir = work / "net"
        net_dir.mkdir()
        plain, _scan = read_osm_extract(osm, net_dir)
        net_file = net_dir / f"{spec.name}.net.xml"
        import_osm(plain, tmerc_proj4(lat, lon), net_file, [], source=str(osm))
        sumocfg = net_dir / f"{spec.name}.sumocfg"
        write_sumocfg(sumocfg, net_file, [])
        toml = work / f"{spec.name}.toml"
        toml.write_text(_scenario_toml(spec, lon, lat), encoding="utf-8")
        scenario = parse_scenario(toml, tomllib.loads(toml.read_text(encoding="utf-8")))
        truth = _truth(scenario, spec)
        scenario = replace(scenario, georef=truth)
        offset = read_net(net_file).net_offset
        built = BuiltNetwork(net_file, None, sumocfg, {}, truth.with_net_offset(offset))
        generated = work / "generated"
        meta = synthesize(scenario, generated, network=built)
        shutil.copytree(generated / "Trajectories", folder / "Trajectories", dirs_exist_ok=True)
        readme = (generated / "SYNTHETIC.md").read_text(encoding="utf-8")
        (folder / "SYNTHETIC.md").write_text(
            f"# SYNTHETIC recording of {spec.paper_name} (OpenStreetMap {osm.name})\n\n"
            "Made by citysim_twin.testing.osm_recording: SUMO traffic on the plain OSM network, "
            "written in the CitySim format with Lat/Lon and measurement noise; no lane "
            "polygons, no signal log. Not real data.\n\n" + readme, encoding="utf-8")
        truth_dir = folder.parent / f"{folder.name}.truth"
        if truth_dir.exists():
            shutil.rmtree(truth_dir)
        shutil.copytree(generated / "ground_truth", truth_dir / "ground_truth")
        shutil.copy2(generated / "ground_truth.json", truth_dir / "ground_truth.json")
        (truth_dir / "georeference.json").write_text(
            json.dumps(truth.describe(), indent=1, default=str), encoding="utf-8")
    return OsmRecording(folder=folder, truth=truth, junction_lonlat=(lon, lat),
                        ground_truth=truth_dir, metadata=meta)


def frame_corners_lonlat(georef: Georeference, frame_size_px: tuple[int, int]
                         ) -> list[tuple[float, float]]:
    """(lon, lat) [deg] of the frame's four corners (for checks on what a fit recovered)."""
    w, h = frame_size_px
    out = []
    for X, Y in ((0, 0), (w, 0), (w, h), (0, h)):
        lon, lat = georef.site_to_wgs84(*georef.px_to_site(float(X), float(Y)))
        out.append((float(lon), float(lat)))
    return out


def bearing_deg(georef: Georeference) -> float:
    """Compass bearing of image +X [deg] of ``georef`` (in [0, 360))."""
    return math.fmod(georef.image_x_bearing_deg + 360.0, 360.0)
