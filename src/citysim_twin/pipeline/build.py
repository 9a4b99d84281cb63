"""The ``build`` job: a site's SUMO network (optionally in a recording's fitted frame), or a plain
network of any OSM extract.

``--from-tracks`` (:func:`build_from_tracks`): the network from the recording's lanes and
movements alone, no OSM (:mod:`citysim_twin.network.track_net`): the site's lane file, or lanes
inferred from the tracks when it has none (:func:`citysim_twin.pipeline.lanes.site_with_lanes`);
with ``--osm`` those lanes refine the extract's import instead. The recording is ``--data`` or
the site's synthetic sample, resolved as every job does
(:func:`citysim_twin.pipeline.recordings.resolve_recording`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.io.signals import SIGNAL_FORMATS, normalise_format
from citysim_twin.network import BuiltNetwork, build_osm_extract, build_site
from citysim_twin.network.build import with_georeference
from citysim_twin.network.refine import LaneEvidence
from citysim_twin.network.track_net import TrackNetwork
from citysim_twin.pipeline.common import JobResult, Progress, check_name, load_site, no_progress, site_folder
from citysim_twin.pipeline.georef import RecordingRead, network_georef, read_recording
from citysim_twin.pipeline.lanes import site_with_lanes
from citysim_twin.pipeline.signals import build_signal_input

SIGNAL_FORMAT_NAMES = (*SIGNAL_FORMATS, "sind")
"""Values of ``--signal-format`` (``sind``: the SinD layout of state-change logs)."""


@dataclass(frozen=True)
class BuildJob:
    """``site`` (name or .toml) or, for a plain network, ``osm`` + ``name`` without a site.

    ``osm``/``signal_log`` override the site's inputs; ``data``: build in the georeference
    fitted to this recording (when it differs from the scenario's); files go to ``out/<name>/``.
    ``signal_format``: the signal file's format (one of ``io.signals.SIGNAL_FORMATS``; default:
    recognised from the file). ``driving_side``: ``"left"``/``"right"`` overrides the side
    found from the map's location (netconvert ``--lefthand``). ``from_tracks``: lay the network
    from the recording's lanes and movements (see the module docstring).
    """

    site: str | None = None
    out: Path = Path("out")
    osm: str | Path | None = None
    name: str | None = None
    signal_log: str | Path | None = None
    data: str | Path | None = None
    signal_format: str | None = None
    driving_side: str | None = None
    from_tracks: bool = False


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
    if job.from_tracks:
        return build_from_tracks(job, progress)
    signal_format = normalise_format(job.signal_format)
    scenario = load_site(job.site)
    folder = site_folder(out, scenario.name)
    georef, evidence = None, None
    signal_log, signals = job.signal_log, None
    if job.data is not None:
        recording = read_recording(scenario, job.data)
        georef, _difference = network_georef(scenario, recording)
        evidence = recording_lane_evidence(recording)
        if signal_log is None:  # --signal-log wins; else the recording's own logs
            signal_log, signals = build_signal_input(scenario, recording, signal_format)
    with progress(f"building {scenario.name}", None):
        built = build_site(scenario, folder, osm=job.osm, signal_log=signal_log,
                           georef=georef, signal_format=signal_format,
                           driving_side=job.driving_side, lane_evidence=evidence,
                           signal_source=signals)
    return BuildResult(built.report, _outputs(folder, scenario.name), folder=folder,
                       network=built)


def build_from_tracks(job: BuildJob, progress: Progress = no_progress) -> BuildResult:
    """``build SITE --from-tracks``: the site's network laid from the lanes (lane file, else
    inferred) and movements of its recording; ``build_report.json`` adds ``lanes_source``,
    ``from_tracks`` (legs or carriageways and branches, lane counts) and
    ``movement_connections`` (movements made vs observed)."""
    assert job.site is not None
    scenario = load_site(job.site)
    folder = site_folder(job.out, scenario.name)
    with progress(f"reading the {scenario.name} recording", None):
        recording = read_recording(scenario, job.data)
    georef, _difference = network_georef(scenario, recording)
    with progress(f"lanes of {scenario.name}", None):
        lanes_scenario, source = site_with_lanes(scenario, recording, out=Path(job.out))
    lanes_scenario = with_georeference(lanes_scenario, georef)
    tracks = TrackNetwork(recording.tracks, lanes_source=source)
    build_scenario = tracks.scenario_for(lanes_scenario, keep_osm=job.osm is not None)
    signal_log, signals = job.signal_log, None
    if signal_log is None:  # --signal-log wins; else the recording's own logs
        signal_log, signals = build_signal_input(build_scenario, recording,
                                                 normalise_format(job.signal_format))
    with progress(f"building {scenario.name} from tracks", None):
        built = build_site(build_scenario, folder, osm=job.osm, signal_log=signal_log,
                           georef=georef, signal_format=normalise_format(job.signal_format),
                           tracks=tracks, driving_side=job.driving_side,
                           lane_evidence=recording_lane_evidence(recording),
                           signal_source=signals)
    return BuildResult(built.report, _outputs(folder, scenario.name), folder=folder,
                       network=built)


def recording_lane_evidence(recording: RecordingRead) -> LaneEvidence:
    """The recording's tracks as evidence of how many lanes a wide polygon holds (a SYNTHETIC
    recording is reported, never decides: it shows the net it was simulated on)."""
    return LaneEvidence(recording.tracks[["track_id", "x", "y"]], recording.label,
                        bool(recording.read.synthetic))


def georef_summary(report: dict) -> str | None:
    """One line on the georeference a site build used and where its map sits: the source, the
    WGS84 fit's largest residual [m], the reconstruction re-placed (nodes moved up to [m]) or a
    user's extract (never moved) and its distance from the lane polygons [m]."""
    geo = report.get("georeference")
    if not isinstance(geo, dict):
        return None
    parts = [str(geo.get("source"))]
    if isinstance(geo.get("wgs84_fit"), dict):
        parts[0] += f" (WGS84 fit residual max {geo['wgs84_fit']['max_m']:.3f} m)"
    placement = geo.get("map") or {}
    if placement.get("kind") == "reconstruction":
        if placement.get("replaced"):
            frame, far = placement["shift_in_frame_max_m"], placement["shift_max_m"]
            parts.append(f"reconstruction re-placed, moved up to {frame:.2f} m in the drone "
                         f"frame ({far:.2f} m at the far ends)")
        else:
            parts.append("reconstruction where it was drawn")
    elif placement.get("kind") == "osm extract":
        shift = placement.get("polygon_shift")
        text = "OSM extract not moved"
        if isinstance(shift, dict):
            text += (f", its lanes miss the lane polygons (within {shift['search_m']:.0f} m)"
                     if shift["distance_m"] is None else
                     f", lane polygons {shift['distance_m']:.1f} m off its lanes")
        parts.append(text)
    return "; ".join(parts)


def _outputs(folder: Path, name: str) -> dict[str, Path]:
    """The files a build wrote, by name (those present)."""
    names = [f"{name}.net.xml", f"{name}.tls.add.xml", f"{name}.fixed_time.add.xml",
             f"{name}.actuated.add.xml", f"{name}.sumocfg", "build_report.json", "provenance.json"]
    return {n: folder / n for n in names if (folder / n).is_file()}
