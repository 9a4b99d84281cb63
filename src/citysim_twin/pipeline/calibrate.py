"""The ``calibrate`` job: car-following parameters from a recording's leader–follower pairs.

Pairs need a lane per row. Where they come from (``lanes_source`` in the report): the
recording's CitySim laneIds / the site's lane polygons when most rows have one; else the lanes of
a built network the rows are map-matched on (:mod:`citysim_twin.replay.mapmatch`: a given
``--network``, the build in ``<out>/<site>/``, or the site's cache build); else lanes inferred
from the tracks (:func:`citysim_twin.pipeline.lanes.site_with_lanes`, when available).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.calibration.executors import check_executor_options
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.pairs import PairOptions
from citysim_twin.calibration.run import CalibrationConfig
from citysim_twin.calibration.run import calibrate as calibrate_tracks
from citysim_twin.calibration.truth import load_truth
from citysim_twin.errors import CitySimTwinError, UserInputError, display_path
from citysim_twin.fileio import OutputSet
from citysim_twin.pipeline.common import JobResult, load_site_or_net, needs_scenario, site_folder
from citysim_twin.pipeline.georef import RecordingRead, job_network, read_recording, recording_entry
from citysim_twin.pipeline.lanes import INFERRED, inferred_lanes, site_with_lanes
from citysim_twin.replay.mapmatch import LaneIndex, MatchOptions, match_tracks
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrateJob:
    """What ``citysim-twin calibrate`` takes (see its ``--help``): ``model`` (idm/eidm/krauss),
    ``backend``, ``min_duration`` [s] of an episode, ``speed_weight`` of the objective,
    ``val_fraction`` held out, ``max_pairs`` subset, ``seed``; ``scheduler`` (Dask address) or
    ``workers`` (local pool); ``network``: the net (``.net.xml`` or build folder) whose lanes
    the rows are map-matched on when the recording has no lanes; outputs in ``out/<site>/``."""

    site: str
    out: Path = Path("out")
    data: str | Path | None = None
    model: str = "idm"
    scheduler: str | None = None
    workers: int = 2
    min_duration: float = 15.0
    max_pairs: int | None = None
    seed: int = 0
    backend: str = "auto"
    speed_weight: float = 1.0
    val_fraction: float = 0.3
    network: str | Path | None = None

    def config(self) -> CalibrationConfig:
        """The calibration settings (validated; messages name the CLI option)."""
        if not (0 <= self.speed_weight < float("inf")):
            raise UserInputError(f"--speed-weight must be >= 0, got {self.speed_weight}")
        if not (0 <= self.val_fraction < 1):
            raise UserInputError(f"--val-fraction must be in [0, 1), got {self.val_fraction}")
        if self.max_pairs is not None and self.max_pairs < 1:
            raise UserInputError(f"--max-pairs must be >= 1, got {self.max_pairs}")
        return CalibrationConfig(
            model=self.model,
            pairs=replace(PairOptions(), min_duration_s=self.min_duration).validate(),
            objective=Objective(speed_weight=self.speed_weight),
            backend=self.backend,
            seed=self.seed,
            max_pairs=self.max_pairs,
            val_fraction=self.val_fraction,
        )


def calibrate(job: CalibrateJob) -> JobResult:
    """Read the recording (and its ground truth, when synthetic), calibrate, write outputs.

    ``report`` = ``calibration_report.json``; ``outputs``: report, vTypes, pairs table, plots,
    staged and swapped in as one set, the report last (the checkpoint of finished pair fits
    stays in ``<out>/<site>/.checkpoint`` whatever happens).
    """
    config = job.config()
    check_executor_options(job.scheduler, job.workers)
    scenario = load_site_or_net(job.site, job.out, job.network)
    needs_scenario(scenario, "calibrate (a recording)")
    site_dir = site_folder(job.out, scenario.name)
    recording = read_recording(scenario, job.data)
    log.info("calibrate %s (%s): %s", scenario.name, config.model, recording.label)
    truth = load_truth(recording.path, {f.segment: f.path for f in recording.read.files})
    tracks, lanes = lanes_for_pairs(scenario, recording, job)
    log.info("calibrate %s: lanes from %s", scenario.name, lanes["lanes_source"])
    with OutputSet(site_dir, "calibrate", last=["calibration_report.json"]) as staged:
        report = calibrate_tracks(
            scenario, config, tracks=tracks, truth=truth, out_dir=job.out,
            scheduler=job.scheduler, workers=job.workers, recording=recording.path,
            report_extra={"georeference": recording_entry(recording)} | lanes,
            staging=staged.path,
        )
    files = report["files"]
    outputs = {"calibration_report.json": site_dir / "calibration_report.json",
               files["vtypes"]: site_dir / files["vtypes"],
               files["pairs_table"]: site_dir / files["pairs_table"]}
    outputs |= {Path(p).name: site_dir / p for p in files["plots"]}
    return JobResult(report, outputs)


MIN_LANE_FRACTION = 0.5
"""Share of rows with a lane (laneId / polygon) above which the recording's own lanes are used."""
RECORDING_LANES = "recording laneIds / lane polygons"
MAP_MATCHED = "map-matched on the network"
NO_LANES = "none"


def lanes_for_pairs(scenario: Scenario, recording: RecordingRead,
                    job: CalibrateJob) -> tuple[pd.DataFrame, dict]:
    """(tracks with a usable ``lane_id``, report keys ``lanes_source`` and ``lanes``).

    The recording's own lanes when at least :data:`MIN_LANE_FRACTION` of its rows have one;
    else its rows map-matched on a network (:func:`map_matched_lanes`); else the tracks as they
    are (``lanes_source`` ``"none"`` and why, named again if no pair is found).
    """
    tracks = recording.tracks
    n = len(tracks)
    on_lane = float((tracks["lane_id"] >= 0).mean()) if n else 0.0
    if on_lane >= MIN_LANE_FRACTION:
        polygons = scenario.lanes_path.name if scenario.lanes_path else None
        return tracks, {"lanes_source": RECORDING_LANES,
                        "lanes": {"rows_on_lane": on_lane, "polygons": polygons}}
    why = [f"only {on_lane:.0%} of the rows have a laneId or lie in a lane polygon"]
    try:
        framed = job_network(scenario, recording, network=job.network, out=job.out)
    except CitySimTwinError as exc:
        why.append(f"no network to map-match on ({exc})")
    else:
        matched, facts = map_matched_lanes(tracks, framed.built.net_file, framed.built.georef)
        if facts["rows_on_lane"] > 0:
            return matched, {"lanes_source": MAP_MATCHED, "lanes": facts}
        why.append(f"no row map-matched on {display_path(framed.built.net_file)}")
    try:
        lane_scenario, source = site_with_lanes(scenario, recording, out=job.out)
    except CitySimTwinError as exc:
        why.append(f"no lanes inferred from the tracks ({exc})")
    else:
        if source == INFERRED:
            inferred, facts = inferred_lanes(tracks, lane_scenario, recording)
            if facts["rows_on_lane"] > 0:
                return inferred, {"lanes_source": INFERRED, "lanes": facts}
            why.append("no row lies in a lane inferred from the tracks")
    return tracks, {"lanes_source": NO_LANES, "lanes": {"rows_on_lane": on_lane, "why": why}}


def map_matched_lanes(tracks: pd.DataFrame, net_file: Path, georef) -> tuple[pd.DataFrame, dict]:
    """``tracks`` with ``lane_id`` = the index of the SUMO lane each row is map-matched on
    (normal lanes; junction-internal lanes and unmatched rows −1, so episodes end in
    junctions), and facts for the report (net, rows on a lane, vehicles matched)."""
    index = LaneIndex.from_net(net_file)
    ordered = tracks.sort_values(["track_id", "frame"], kind="stable")
    matches, report = match_tracks(ordered, georef, index, MatchOptions())
    lane = np.full(len(ordered), -1, np.int64)
    tid = ordered["track_id"].to_numpy()
    bounds = np.r_[0, np.flatnonzero(np.diff(tid)) + 1, len(tid)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        m = matches.get(int(tid[a]))
        if m is None or not m.ok:
            continue
        k = np.asarray(m.lane, np.int64)
        ok = (k >= 0) & m.matched
        k = np.where(ok, k, 0)
        lane[a:b] = np.where(ok & ~index.internal[k], k, -1)
    out = ordered.copy()
    out["lane_id"] = lane.astype(tracks["lane_id"].dtype)
    out = out.loc[tracks.index]
    out.attrs = dict(tracks.attrs)
    lanes_used = np.unique(lane[lane >= 0])
    return out, {"network": str(net_file), "rows_on_lane": float((lane >= 0).mean()),
                 "vehicles_matched": report.matched_vehicles, "vehicles": report.vehicles,
                 "sumo_lanes": len(lanes_used),
                 "lane_ids": "index of the SUMO lane in the network's lane list "
                             "(junction-internal lanes: -1)"}
