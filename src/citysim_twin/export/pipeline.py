"""Export a SUMO network (plus OSM buildings, plus optional traffic) as a 3D base map.

:func:`export_network` is the recipe (the export *job* — which network, which tracks, which
georeference — is :func:`citysim_twin.pipeline.export`): read the net → build the scene →
write USD (tiled into payloads above a triangle threshold) → optional OpenDRIVE / glTF /
animated traffic → validate → ``export_report.json``. Everything is written into a staging folder first and
swapped into ``out_dir`` as one set, the report last (:class:`citysim_twin.fileio.OutputSet`),
so an interrupted or disk-full export never leaves half-written files.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from citysim_twin.console import progress_task
from citysim_twin.errors import UserInputError
from citysim_twin.export import formats as fmt
from citysim_twin.export.frame import FRAME_DESCRIPTION, georeference_for_net
from citysim_twin.export.netgeom import read_net_geometry
from citysim_twin.export.osm_buildings import read_buildings
from citysim_twin.export.scene import build_scene
from citysim_twin.export.traffic import write_traffic_stage
from citysim_twin.export.usd_stage import write_stage
from citysim_twin.export.validate import validate_stage
from citysim_twin.fileio import OutputSet, write_json
from citysim_twin.geo import Georeference

log = logging.getLogger(__name__)

FORMATS = ("usd", "xodr", "gltf")
DEFAULT_TILE_SIZE_M = 500.0
DEFAULT_TILE_THRESHOLD = 50_000
"""triangles above which the map is split into square tiles written as payloads"""
REPORT_NAME = "export_report.json"


@dataclass(frozen=True)
class ExportResult:
    """Files written (by kind: usd, tiles, xodr, gltf, traffic, report) and the report dict."""

    files: dict[str, list[Path]]
    report: dict


def georef_info(georef: Georeference) -> dict:
    """What goes into the stage's custom layer data (plain JSON-able types)."""
    return {
        "proj4": georef.proj4,
        "origin_lat": float(georef.origin_lat),
        "origin_lon": float(georef.origin_lon),
        "net_offset": [float(v) for v in georef.net_offset],
        "frame": FRAME_DESCRIPTION,
        "approximate": bool(georef.approximate),
    }


def buildings_in_local(osm_file: Path, georef: Georeference) -> list:
    """OSM footprints projected to local metres: [(osm_id, outer, holes, height, base, kind)]."""
    def to_local(ring):
        lon, lat = np.asarray(ring, float).T
        e, n = georef.wgs84_to_local(lon, lat)
        return np.column_stack([e, n])

    return [
        (b.osm_id, to_local(b.outer), [to_local(h) for h in b.holes], b.height_m, b.base_m, b.kind)
        for b in read_buildings(osm_file)
    ]


def export_network(
    net_file: str | Path,
    out_dir: str | Path,
    name: str,
    *,
    georef: Georeference | None = None,
    osm_file: str | Path | None = None,
    formats: tuple[str, ...] = FORMATS,
    usda: bool = False,
    tracks=None,
    tile_size: float = DEFAULT_TILE_SIZE_M,
    tile_threshold: int = DEFAULT_TILE_THRESHOLD,
    validate: bool = True,
    report_extra: dict | None = None,
) -> ExportResult:
    """Export ``net_file`` into ``out_dir`` as ``<name>.usdc`` (``.usda`` with ``usda``; the USD is
    always written) plus the other ``formats`` (``xodr`` → ``<name>.xodr``, ``gltf`` →
    ``<name>.glb``) and, with ``tracks`` (canonical track table, site frame),
    ``<name>_traffic.usdc``.

    ``georef``: the site's georeference (its net offset is replaced by the net's); without it the
    net's own tmerc projection is used. Report: prims, meshes, triangles (of the base map with
    payloads loaded), bytes (USD base map incl. tiles), seconds (wall time), validation_errors
    (count; each is logged), plus ``report_extra`` (e.g. the georeference entry).
    """
    t0 = time.perf_counter()
    unknown = set(formats) - set(FORMATS)
    if unknown:
        raise UserInputError(f"unknown export format(s) {sorted(unknown)}; choose from {FORMATS}")
    net_file = Path(net_file)
    out_dir = Path(out_dir)
    # read, scene, USD (always written), other formats, traffic, checks
    steps = 4 + len(set(formats) - {"usd"}) + (tracks is not None)
    with progress_task(f"export {name}", steps) as advance:
        geom = read_net_geometry(net_file)
        georef = georeference_for_net(geom.proj, geom.net_offset, georef)
        info = georef_info(georef)
        buildings = buildings_in_local(Path(osm_file), georef) if osm_file else None
        advance()
        scene = build_scene(geom, buildings, tile_size=tile_size)
        tiled = scene.triangles > tile_threshold
        if not tiled:
            scene = scene.untiled()
        log.info("%s: %d parts, %d triangles%s", name, len(scene.parts), scene.triangles,
                 f", tiled at {tile_size:g} m" if tiled else "")
        advance()
        with OutputSet(out_dir, "export", last=[REPORT_NAME],
                       stale=[f"{name}_tiles"]) as outputs:  # an earlier tiled export's tiles
            tmp = outputs.path
            files: dict[str, list[Path]] = {}
            usd_name = f"{name}.usda" if usda else f"{name}.usdc"
            written = write_stage(scene, tmp / usd_name, info, tiled=tiled)
            files["usd"] = [written[0]]
            files["tiles"] = written[1:]
            advance()
            if "xodr" in formats:
                files["xodr"] = [fmt.write_opendrive(net_file, tmp / f"{name}.xodr", geom.net_offset)]
                advance()
            if "gltf" in formats:
                files["gltf"] = [fmt.write_gltf(scene, tmp / f"{name}.glb")]
                advance()
            if tracks is not None:
                tpath = tmp / f"{name}_traffic.usdc"
                counts = write_traffic_stage(tracks, georef, tpath, f"./{usd_name}", info)
                log.info("%s: %d vehicles, %d samples at %g Hz", tpath.name, counts["vehicles"],
                         counts["samples"], counts["fps"])
                files["traffic"] = [tpath]
                advance()
            errors: list[str] = []
            check = None
            if validate:
                check = validate_stage(tmp / usd_name)
                errors = check.errors
                if "traffic" in files:
                    errors += [f"traffic: {e}" for e in validate_stage(files["traffic"][0]).errors]
            advance()
            for e in errors:
                log.warning("validation: %s", e)
            usd_bytes = sum(p.stat().st_size for p in files["usd"] + files["tiles"])
            report = {
                "prims": check.prims if check else None,
                "meshes": check.meshes if check else len(scene.parts),
                "triangles": check.triangles if check else scene.triangles,
                "bytes": usd_bytes,
                "seconds": round(time.perf_counter() - t0, 3),
                "validation_errors": len(errors) if validate else None,
            } | (report_extra or {})
            write_json(tmp / REPORT_NAME, report)
            files["report"] = [tmp / REPORT_NAME]
        final = {kind: [outputs.final(p) for p in paths] for kind, paths in files.items()}
    return ExportResult(final, report)

