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

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.geo import Georeference
from citysim_twin.io.citysim import ReadReport, read_tracks
from citysim_twin.network import BuiltNetwork, ensure_network
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

FRAME_TOLERANCE_M = 0.01
"""Largest displacement [m] (frame corners and centre, pixels and site metres → local) at which a
recording's fitted georeference still counts as the scenario's for the network build."""
FITTED = "fitted"
SCENARIO_ESTIMATE = "scenario estimate"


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
    """A resolved and read recording: where it is, its canonical tracks and the read report."""

    path: Path
    tracks: pd.DataFrame
    read: ReadReport

    @property
    def georef(self) -> Georeference:
        """The recording's georeference (scenario's with the fitted scale / WGS84 transform)."""
        return self.read.georef

    @property
    def georef_source(self) -> str:
        return georef_source(self.read)

    @property
    def label(self) -> str:
        """The recording's path as shown to users."""
        return display_path(self.path)


def read_recording(scenario: Scenario, data: str | Path | None = None, *,
                   strict: bool = False) -> RecordingRead:
    """Resolve (``data`` or the site's default recording) and read a recording."""
    path = resolve_recording(scenario, data)
    tracks, report = read_tracks(path, scenario, strict=strict)
    return RecordingRead(path, tracks, report)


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
