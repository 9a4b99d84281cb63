"""The ``plot`` job: the site figures of one recording (and of simulated tracks beside it).

Gathers what the figures draw from — the recording's canonical tracks and georeference, the
lane polygons in site metres, the network's lanes (built or reused from the cache), each
segment's signal log, the simulated tracks (``--tracks`` or the site folder's
``replay_tracks.parquet``) — and hands them to :func:`citysim_twin.plots.write_plots`.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from citysim_twin.errors import display_path
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.io.signals.segments import read_segment_logs
from citysim_twin.network.netxml import read_net
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.georef import (
    RecordingRead,
    network_for,
    read_recording,
    read_track_file,
    recording_entry,
)
from citysim_twin.plots import (
    FIGURES,
    FigureSource,
    PlotOutcome,
    SignalSegment,
    SiteData,
    write_plots,
)
from citysim_twin.plots.draw import check_what
from citysim_twin.plots.measures import segment_offsets
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

REPLAY_TRACKS = "replay_tracks.parquet"
REPLAY_REPORT = "replay_report.json"
__all__ = ["FIGURES", "PlotJob", "PlotResult", "plot"]


@dataclass(frozen=True)
class PlotJob:
    """``data``: the recording (default: the site's sample); ``tracks``: simulated tracks to set
    beside it (default: ``<out>/<site>/replay_tracks.parquet`` when it exists); ``what``: figure
    names of :data:`citysim_twin.plots.FIGURES` (empty: all); ``network``: draw the network's
    lanes (builds or reuses the site network). Outputs: ``<out>/<site>/plots/`` and
    ``<out>/<site>/plot_report.json``."""

    site: str
    out: Path = Path("out")
    data: str | Path | None = None
    tracks: str | Path | None = None
    what: tuple[str, ...] = ()
    network: bool = True


@dataclass
class PlotResult(JobResult):
    """``report`` = ``plot_report.json``; ``outcome`` the figures drawn (with their data);
    ``folder`` the site folder."""

    outcome: PlotOutcome | None = None
    folder: Path = field(default_factory=Path)


def frame_extent(scenario: Scenario, recording: RecordingRead) -> tuple[float, float, float, float]:
    """The drone frame in site metres: (x0, x1, y0, y1)."""
    w, h = scenario.frame_size_px
    x, y = recording.georef.px_to_site(np.array([0.0, w, w, 0.0]), np.array([0.0, 0.0, h, h]))
    return float(x.min()), float(x.max()), float(y.min()), float(y.max())


def junction_centre(scenario: Scenario, recording: RecordingRead) -> tuple[float, float]:
    """The site's centre in site metres: the georeference anchor pixel (the junction centre of
    intersection sites), else the frame's centre."""
    anchor = scenario.georeference.anchor_px if scenario.georeference is not None else None
    if anchor is None:
        w, h = scenario.frame_size_px
        anchor = (w / 2.0, h / 2.0)
    x, y = recording.georef.px_to_site(anchor[0], anchor[1])
    return float(x), float(y)


def lane_outlines(scenario: Scenario, recording: RecordingRead) -> dict[int, np.ndarray]:
    """laneId → lane polygon in site metres (empty without a lane file)."""
    if scenario.lanes_path is None or not Path(scenario.lanes_path).is_file():
        return {}
    georef = recording.georef
    out: dict[int, np.ndarray] = {}
    for i, poly in enumerate(site_lane_polygons(scenario)):
        x, y = georef.px_to_site(poly[:, 0], poly[:, 1])
        out[i] = np.column_stack([x, y])
    return out


def network_lanes(scenario: Scenario, recording: RecordingRead) -> tuple[list[np.ndarray], str]:
    """The network's lane shapes in site metres and the net file they come from."""
    framed = network_for(scenario, recording)
    net = read_net(framed.built.net_file)
    georef = framed.built.georef
    shapes = []
    for lane in net.lanes + net.internal_lanes:
        x, y = georef.sumo_to_site(lane.shape[:, 0], lane.shape[:, 1])
        shapes.append(np.column_stack([x, y]))
    return shapes, display_path(framed.built.net_file)


def signal_segments(scenario: Scenario, recording: RecordingRead) -> list[SignalSegment]:
    """Each segment's signal log with its offset on the figures' continuous clock."""
    if scenario.signal_format is None:
        return []
    offsets = segment_offsets(recording.tracks)
    return [SignalSegment(s.log, offsets[s.segment])
            for s in read_segment_logs(recording.path, scenario, recording.tracks)
            if s is not None and s.segment in offsets]


def simulated_tracks(scenario: Scenario, job: PlotJob) -> RecordingRead | None:
    """``job.tracks``, else the site folder's replay output, else None."""
    if job.tracks is not None:
        return read_track_file(scenario, job.tracks)
    default = Path(job.out) / scenario.name / REPLAY_TRACKS
    return read_track_file(scenario, default) if default.is_file() else None


def replayed_recording(simulated: RecordingRead) -> str | None:
    """The recording a replay output was made from (its ``replay_report.json``), if known."""
    report_path = simulated.path.parent / REPLAY_REPORT
    if simulated.path.name != REPLAY_TRACKS or not report_path.is_file():
        return None
    try:
        value = json.loads(report_path.read_text(encoding="utf-8")).get("recording")
    except (OSError, ValueError, AttributeError):
        return None
    return value if isinstance(value, str) else None


def same_path(a: str | Path, b: str | Path) -> bool:
    """True when both name the same file or folder."""
    return Path(a).expanduser().resolve() == Path(b).expanduser().resolve()


def plot(job: PlotJob) -> PlotResult:
    """Draw the site figures of a recording; see :class:`PlotJob`."""
    what = check_what(job.what)
    scenario = load_site(job.site)
    recording = read_recording(scenario, job.data)
    log.info("plot %s: %s (%s georeference)", scenario.name, recording.label,
             recording.georef_source)
    simulated = simulated_tracks(scenario, job) if "compare" in what else None
    net_shapes, net_file = network_lanes(scenario, recording) if job.network else ([], None)
    synthetic = bool(recording.read.synthetic or recording.tracks.attrs.get("synthetic"))
    data = SiteData(
        tracks=recording.tracks,
        source=FigureSource(scenario.name, recording.label, synthetic),
        georef=recording.georef, kind=scenario.kind,
        outlines=lane_outlines(scenario, recording), roles=lane_roles(scenario),
        extent=frame_extent(scenario, recording), centre=junction_centre(scenario, recording),
        net_lanes=net_shapes, signals=signal_segments(scenario, recording),
        simulated=None if simulated is None else simulated.tracks,
        simulated_label="" if simulated is None else simulated.label,
        rights=str(scenario.section("build").get("rights", "permissive")),
    )
    replayed = None
    if simulated is not None:
        replayed = replayed_recording(simulated)
        if replayed is not None and not same_path(replayed, recording.path):
            log.warning("%s replays %s, not %s: the observed-vs-simulated figure compares two "
                        "recordings", simulated.label, replayed, recording.label)
    extra = {
        "georeference": recording_entry(recording),
        "inputs": {"recording": recording.label, "network": net_file,
                   "simulated_tracks": None if simulated is None else simulated.label,
                   "simulated_from_recording": replayed,
                   "signal_logs": [s.log.source for s in data.signals]},
        "what": list(what),
    }
    folder = site_folder(job.out, scenario.name)
    outcome = write_plots(data, folder, what, extra)
    return PlotResult(outcome.report, outcome.paths, outcome=outcome, folder=folder)
