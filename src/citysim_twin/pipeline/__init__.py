"""The jobs behind every command, as plain functions: typed options in, result out.

Each job takes a frozen options dataclass and returns a :class:`JobResult` (or a subclass) with
``report`` (the dict written as the job's JSON report) and ``outputs`` (name → path of the files
written). The CLI (``citysim_twin.commands``) only parses arguments, calls one job and prints;
tests and users call the same functions::

    from citysim_twin import pipeline

    result = pipeline.replay(pipeline.ReplayJob("intersection_a", mode="model"))
    print(result.report["vehicles_replayed"], result.outputs)

A job on a recording uses the georeference fitted to it (:mod:`citysim_twin.pipeline.georef`)
and records it in its report under ``georeference`` (``source``: ``fitted`` or ``scenario
estimate``).
"""

from citysim_twin.pipeline.build import BuildJob, BuildResult, build
from citysim_twin.pipeline.calibrate import CalibrateJob, calibrate
from citysim_twin.pipeline.common import JobResult, Progress, no_progress
from citysim_twin.pipeline.conflicts import ConflictsJob, ConflictsResult, conflicts
from citysim_twin.pipeline.cosim import CosimJob, CosimResult, cosim
from citysim_twin.pipeline.export import ExportJob, ExportJobResult, export
from citysim_twin.pipeline.georef import RecordingRead, network_for, read_recording
from citysim_twin.pipeline.info import InfoJob, SitesResult, info, sites
from citysim_twin.pipeline.lanes import (
    LanesInferJob,
    LanesInferResult,
    infer_site_lanes,
    site_with_lanes,
)
from citysim_twin.pipeline.plot import PlotJob, PlotResult, plot
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.pipeline.replay import ReplayJob, ReplayResult, replay
from citysim_twin.pipeline.report import ReportJob, ReportResult, report
from citysim_twin.pipeline.signals import SignalsInferJob, SignalsInferResult, infer_signals
from citysim_twin.pipeline.site_init import SiteInitJob, SiteInitResult, site_init
from citysim_twin.pipeline.sweep import SweepJob, SweepResult, sweep
from citysim_twin.pipeline.synthesize import SynthesizeJob, SynthesizeResult, synthesize

__all__ = [
    "BuildJob", "BuildResult", "CalibrateJob", "ConflictsJob", "ConflictsResult", "CosimJob",
    "CosimResult", "ExportJob", "ExportJobResult", "InfoJob", "JobResult", "Progress",
    "RecordingRead", "ReplayJob", "ReplayResult", "SitesResult", "SynthesizeJob",
    "SynthesizeResult", "build", "calibrate", "conflicts", "cosim", "export", "info",
    "network_for", "no_progress", "read_recording", "replay", "resolve_recording", "sites",
    "synthesize",
    "PlotJob", "PlotResult", "ReportJob", "ReportResult", "plot", "report",
    "SignalsInferJob", "SignalsInferResult", "infer_signals",
    "SiteInitJob", "SiteInitResult", "site_init",
    "LanesInferJob", "LanesInferResult", "infer_site_lanes", "site_with_lanes",
    "SweepJob", "SweepResult", "sweep",
]
