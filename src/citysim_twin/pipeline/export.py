"""The ``export`` job: which network (the site's build, in a recording's fitted frame when tracks
are animated, or a given ``.net.xml``), which buildings and tracks, then
:func:`citysim_twin.export.pipeline.export_network`."""

from __future__ import annotations

import json
import logging
import math
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.export.pipeline import (
    DEFAULT_TILE_SIZE_M,
    DEFAULT_TILE_THRESHOLD,
    FORMATS,
    export_network,
)
from citysim_twin.io.citysim import read_tracks
from citysim_twin.pipeline.common import (
    JobResult,
    check_out_root,
    load_site_or_net,
    needs_scenario,
    site_folder,
)
from citysim_twin.pipeline.georef import RecordingRead, job_network
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

FORMAT_CHOICES = FORMATS + ("usda", "all")
"""``formats`` values: a format, ``usda`` (USD as text) or ``all`` (usd, xodr, gltf)."""


@dataclass(frozen=True)
class ExportJob:
    """``site`` (bundled name or .toml, the name of a plain OSM build in ``out``; with
    ``network``: any name); ``formats`` (see :data:`FORMAT_CHOICES`; the USD base map is always
    written); ``tracks``: a CitySim file/folder (or ``sample``, the bundled sample) to animate;
    ``network``: this ``.net.xml`` or build folder instead of the site's build (default: the
    build in ``out/<site>/`` of a site without lane polygons, else the cache build), in the
    net's own projection and offset; ``osm``: building footprints (default: the network's own
    extract); tiling ``tile_size`` [m] / ``tile_threshold`` [triangles]; outputs in
    ``out/<name>/``."""

    site: str
    out: Path = Path("out")
    formats: tuple[str, ...] = ("all",)
    tracks: str | None = None
    network: str | Path | None = None
    osm: str | Path | None = None
    tile_size: float | None = None
    tile_threshold: int | None = None
    validate: bool = True


@dataclass
class ExportJobResult(JobResult):
    """``report`` = ``export_report.json``; ``files``: paths by kind (usd, tiles, xodr, gltf,
    traffic, report)."""

    files: dict[str, list[Path]] | None = None

    @property
    def validation_failed(self) -> bool:
        return bool(self.report.get("validation_errors"))


def check_export_job(job: ExportJob) -> None:
    """Refuse impossible options before any work (messages name the option)."""
    if job.tile_size is not None and not (0 < job.tile_size < math.inf):
        raise UserInputError(f"--tile-size {job.tile_size}: the tile edge must be a finite "
                             "number of metres > 0")
    if job.tile_threshold is not None and job.tile_threshold < 1:
        raise UserInputError(f"--tile-threshold {job.tile_threshold}: the triangle count above "
                             "which a map is tiled must be >= 1")
    unknown = sorted(set(job.formats) - set(FORMAT_CHOICES))
    if unknown:
        raise UserInputError(f"--format {unknown[0]}: unknown; choose from {FORMAT_CHOICES}")
    check_out_root(job.out)


def export(job: ExportJob) -> ExportJobResult:
    """Export the site's (or the given) network as a 3D base map; see :class:`ExportJob`."""
    check_export_job(job)
    formats = list(job.formats) or ["all"]
    chosen: set[str] = set()
    for f in formats:
        chosen |= set(FORMATS) if f == "all" else {"usd" if f == "usda" else f}
    scenario = load_site_or_net(job.site, job.out, job.network)
    if job.tracks:
        needs_scenario(scenario, "export --tracks")
    recording = _read_tracks(job.tracks, scenario) if job.tracks else None
    framed = job_network(scenario, recording, network=job.network, out=job.out)
    net_file, georef, name = framed.built.net_file, framed.built.georef, scenario.name
    entry = framed.entry
    osm = job.osm or osm_of_build(net_file)
    log.info("export %s: %s (%s georeference)%s", name, net_file, entry["source"],
             f", tracks {recording.label}" if recording else "")
    result = export_network(
        net_file, site_folder(job.out, name), name, georef=georef, osm_file=osm,
        formats=tuple(f for f in FORMATS if f in chosen), usda="usda" in formats,
        tracks=recording.tracks if recording else None, validate=job.validate,
        tile_size=DEFAULT_TILE_SIZE_M if job.tile_size is None else job.tile_size,
        tile_threshold=DEFAULT_TILE_THRESHOLD if job.tile_threshold is None else job.tile_threshold,
        report_extra={"georeference": entry},
    )
    outputs = {p.name: p for paths in result.files.values() for p in paths}
    return ExportJobResult(result.report, outputs, files=result.files)


def osm_of_build(net_file: Path) -> Path | None:
    """The OSM extract a network was built from (its provenance.json), if any and present."""
    prov = Path(net_file).parent / "provenance.json"
    try:
        data = json.loads(prov.read_text(encoding="utf-8"))
        path = Path(data["inputs"]["osm"]["path"])
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return path if path.is_file() else None


def _read_tracks(source: str, scenario: Scenario) -> RecordingRead:
    """The tracks to animate: a CitySim file/folder, or the scenario's bundled sample."""
    if source == "sample":
        sample = scenario.sample_dir
        if sample is None or not sample.exists():
            raise UserInputError(f"site {scenario.name} has no bundled sample recording")
        source = str(sample)
    tracks, report = read_tracks(source, scenario)
    return RecordingRead(Path(source), tracks, report)
