"""The ``build`` job: a site's SUMO network (optionally in a recording's fitted frame), or a plain
network of any OSM extract."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.io.signals import SIGNAL_FORMATS, normalise_format
from citysim_twin.network import BuiltNetwork, build_osm_extract, build_site
from citysim_twin.pipeline.common import JobResult, Progress, check_name, load_site, no_progress, site_folder
from citysim_twin.pipeline.georef import network_georef, read_recording

SIGNAL_FORMAT_NAMES = (*SIGNAL_FORMATS, "sind")
"""Values of ``--signal-format`` (``sind``: the SinD layout of state-change logs)."""


@dataclass(frozen=True)
class BuildJob:
    """``site`` (name or .toml) or, for a plain network, ``osm`` + ``name`` without a site.

    ``osm``/``signal_log`` override the site's inputs; ``data``: build in the georeference
    fitted to this recording (when it differs from the scenario's); files go to ``out/<name>/``.
    ``signal_format``: the signal file's format (one of ``io.signals.SIGNAL_FORMATS``; default:
    recognised from the file). ``driving_side``: ``"left"``/``"right"`` overrides the side
    found from the map's location (netconvert ``--lefthand``).
    """

    site: str | None = None
    out: Path = Path("out")
    osm: str | Path | None = None
    name: str | None = None
    signal_log: str | Path | None = None
    data: str | Path | None = None
    signal_format: str | None = None
    driving_side: str | None = None


@dataclass
class BuildResult(JobResult):
    """``report`` = ``build_report.json``; ``folder`` holds the build; ``network`` for site builds."""

    folder: Path = Path()
    network: BuiltNetwork | None = None


def build(job: BuildJob, progress: Progress = no_progress) -> BuildResult:
    """Build a network; see :class:`BuildJob`."""
    out = Path(job.out)
    if job.site is None:
        if job.osm and job.name is not None:
            check_name(job.name, "--name")
        if not (job.osm and job.name):
            raise UserInputError("give a SITE, or --osm FILE --name NAME for a plain network")
        if job.data is not None:
            raise UserInputError("--data needs a SITE (its recording's georeference)")
        folder = site_folder(out, job.name, "--name")
        with progress(f"building {job.name} from {job.osm}", None):
            report = build_osm_extract(job.osm, job.name, folder, driving_side=job.driving_side)
        return BuildResult(report, _outputs(folder, job.name), folder=folder)
    if job.name:
        raise UserInputError("--name is only for plain builds (--osm FILE --name NAME, no SITE)")
    signal_format = normalise_format(job.signal_format)
    scenario = load_site(job.site)
    folder = site_folder(out, scenario.name)
    georef = None
    if job.data is not None:
        georef, _difference = network_georef(scenario, read_recording(scenario, job.data))
    with progress(f"building {scenario.name}", None):
        built = build_site(scenario, folder, osm=job.osm, signal_log=job.signal_log,
                           georef=georef, signal_format=signal_format,
                           driving_side=job.driving_side)
    return BuildResult(built.report, _outputs(folder, scenario.name), folder=folder,
                       network=built)


def _outputs(folder: Path, name: str) -> dict[str, Path]:
    """The files a build wrote, by name (those present)."""
    names = [f"{name}.net.xml", f"{name}.tls.add.xml", f"{name}.fixed_time.add.xml",
             f"{name}.actuated.add.xml", f"{name}.sumocfg", "build_report.json", "provenance.json"]
    return {n: folder / n for n in names if (folder / n).is_file()}
