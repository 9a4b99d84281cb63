"""The ``replay`` job: a recording's vehicles in SUMO (exact, model-driven or hybrid).

Recipe: resolve and read the recording → network in its fitted frame
(:func:`citysim_twin.pipeline.georef.network_for`) → per-segment signal programmes from the
recording's own logs → :func:`citysim_twin.replay.run.replay_tracks` → CitySim lane ids of the
simulated boxes → optional observed-vs-simulated conflict comparison → outputs (one
:class:`citysim_twin.fileio.OutputSet`: staged, swapped into ``<out>/<site>/`` at the end, the
report last).
"""

from __future__ import annotations

import logging
import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet
from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.io.signals.segments import read_segment_logs
from citysim_twin.network import BuiltNetwork
from citysim_twin.pipeline.common import (
    JobResult,
    Progress,
    check_out_root,
    load_site_or_net,
    needs_scenario,
    no_progress,
    site_folder,
)
from citysim_twin.pipeline.datasets import replayable
from citysim_twin.pipeline.georef import job_network, read_recording
from citysim_twin.replay.mapmatch import MatchOptions
from citysim_twin.replay.plan import resample_tracks, step_length_s
from citysim_twin.replay.run import ReplayOptions, ReplayOutcome, replay_tracks, write_outputs
from citysim_twin.replay.select import select_vehicles
from citysim_twin.replay.signals import write_tls_for_log
from citysim_twin.safety.comparison import compare
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ReplayJob:
    """What ``citysim-twin replay`` takes (see its ``--help``).

    ``mode``: ``exact`` (moveToXY every step) or ``model`` (SUMO drives the observed demand);
    ``simulate_ids``: hybrid selector (ids, ``first:N``, ``random:N[:SEED]``, ``lane:K``);
    ``step_frames``: data frames per SUMO step; ``duration`` [s] per segment; ``network``: any
    built net (a ``.net.xml`` or a build folder, replayed in its own projection) or the folder to
    build the site's network in (default: the build in ``out/<site>/`` of a site without lane
    polygons, else the cache); ``compare``: observed vs simulated conflicts (model-driven).
    """

    site: str
    out: Path = Path("out")
    data: str | Path | None = None
    network: str | Path | None = None
    mode: str = "exact"
    simulate_ids: str | None = None
    vtypes: Path | None = None
    step_frames: int = 3
    duration: float | None = None
    max_match_distance: float = 5.0
    fcd: bool = False
    gui: bool = False
    compare: bool = False
    seed: int = 42


@dataclass
class ReplayResult(JobResult):
    """``report`` = ``replay_report.json``; ``outcome`` holds the simulated tracks and vehicles;
    ``network`` the network replayed on (its ``georef`` is the frame used)."""

    outcome: ReplayOutcome | None = None
    network: BuiltNetwork | None = None

    @property
    def targets_missed(self) -> bool:
        """Exact replay missed its fidelity targets (the CLI exits 1)."""
        return "targets" in self.report and not self.report["targets"]["met"]


def check_replay_job(job: ReplayJob) -> None:
    """Refuse impossible options before any work (messages name the option)."""
    if job.gui and not os.environ.get("DISPLAY"):
        raise UserInputError("--gui needs a display, but DISPLAY is not set")
    if job.compare and job.mode != "model" and not job.simulate_ids:
        raise UserInputError("--compare compares model-driven with observed behaviour: use --mode model")
    if job.vtypes and not Path(job.vtypes).is_file():
        raise UserInputError(f"{job.vtypes}: vType file not found (--vtypes)")
    if job.network is not None and Path(job.network).is_file() \
            and not str(job.network).endswith(".net.xml"):
        raise UserInputError(f"{job.network}: --network takes a SUMO .net.xml, a build folder "
                             "or the folder to build the site's network in")
    if job.duration is not None and not (0 < job.duration < math.inf):
        raise UserInputError(f"--duration: the replay duration must be > 0 s, got {job.duration}")
    if job.step_frames < 1:
        raise UserInputError(f"--step-frames must be >= 1, got {job.step_frames}")
    if not (0 < job.max_match_distance < math.inf):
        raise UserInputError(f"--max-match-distance must be > 0 m, got {job.max_match_distance}")
    if job.network is not None and not Path(job.network).is_file():
        check_out_root(job.network, "--network")


def replay(job: ReplayJob, progress: Progress = no_progress) -> ReplayResult:
    """Replay a recording of ``job.site`` in SUMO and write the outputs; see :class:`ReplayJob`."""
    check_replay_job(job)
    scenario = load_site_or_net(job.site, job.out, job.network)
    needs_scenario(scenario, "replay (a recording)")
    out_dir = site_folder(job.out, scenario.name)
    step_length_s(job.step_frames, scenario.fps)  # fail early on an impossible step
    recording = read_recording(scenario, job.data)
    framed = job_network(scenario, recording, network=job.network, out=job.out)
    built = framed.built
    log.info("replay %s (%s): %s on %s (%s georeference, %s frame)", scenario.name, job.mode,
             recording.label, built.net_file, framed.entry["source"],
             framed.entry["network_frame"])
    tracks, pedestrians = replayable(recording.tracks)  # SUMO replays vehicles, not pedestrians
    if job.duration is not None:
        t0 = tracks.groupby("segment")["t"].transform("min")
        tracks = tracks[tracks["t"] - t0 <= job.duration].reset_index(drop=True)
    simulate = select_vehicles(tracks, job.simulate_ids) if job.simulate_ids else set()
    stale = ["replay_vehicles.csv", "replay_fcd*.xml"]  # of an earlier run in another mode
    with OutputSet(out_dir, "replay", last=["replay_report.json"], stale=stale) as outputs:
        work = outputs.path / ".work"  # signal programmes and SUMO's FCD while it runs
        work.mkdir()
        signals, segment_tls = signal_programmes(recording.path, scenario, built, work,
                                                 recording.tracks)
        options = ReplayOptions(
            mode=job.mode,
            simulate_ids=simulate,
            step_frames=job.step_frames,
            vtypes_file=Path(job.vtypes) if job.vtypes else None,
            additional=[] if segment_tls else ([built.tls_file] if built.tls_file else []),
            segment_additional=segment_tls,
            fcd_file=work / "replay_fcd.xml" if job.fcd else None,
            gui=job.gui,
            seed=job.seed,
            match=MatchOptions(max_distance_m=job.max_match_distance),
        )
        span = tracks.groupby("segment")["frame"].agg(lambda f: f.max() - f.min())
        total = int((span // job.step_frames + 1).sum()) if len(tracks) else None
        with progress(f"replay {scenario.name} ({job.mode})", total) as advance:
            outcome = replay_tracks(tracks, built.net_file, built.georef, options,
                                    fps=scenario.fps, advance=advance)
        outcome.report["site"] = scenario.name
        outcome.report["recording"] = str(recording.path)
        outcome.report["network"] = str(built.net_file)
        outcome.report["signals"] = signals
        outcome.report["pedestrians_not_replayed"] = pedestrians
        outcome.report["georeference"] = framed.entry
        if job.compare:
            outcome.report["compare"] = compare_conflicts_of(tracks, outcome, scenario,
                                                             job.step_frames)
        add_lane_ids(outcome.tracks, scenario, built.georef)
        staged = write_outputs(outputs.path, outcome, staged=work)
    written = [outputs.final(p) for p in staged]
    return ReplayResult(outcome.report, {p.name: p for p in written}, outcome=outcome,
                        network=built)


def signal_programmes(source: Path, scenario: Scenario, built: BuiltNetwork,
                      folder: Path, tracks: pd.DataFrame) -> tuple[dict, dict[int, Sequence[Path]]]:
    """Per-segment tlLogic from the recording's own signal logs (else the network's programme),
    each on its segment's clock (:func:`~citysim_twin.io.signals.segments.read_segment_logs`
    on the recording's ``tracks``): (report entry, {segment: [additional file]})."""
    logs = read_segment_logs(source, scenario, tracks) if built.tls_file else []
    segment_tls: dict[int, Sequence[Path]] = {}
    facts = []
    for seg_log in logs:
        if seg_log is None:
            continue
        out = folder / f".segment{seg_log.segment}.tls.add.xml"
        facts.append(write_tls_for_log(built.net_file, built.georef, scenario, seg_log, out)
                     | {"segment": seg_log.segment})
        segment_tls[seg_log.segment] = [out]
    if segment_tls:
        return {"source": "recording signal logs", "programmes": facts}, segment_tls
    if built.tls_file:
        return {"source": "network programme (not this recording's log)",
                "file": str(built.tls_file)}, {}
    return {"source": "none"}, {}


def add_lane_ids(tracks: pd.DataFrame, scenario: Scenario, georef: Georeference) -> None:
    """CitySim lane polygon index (official rule) of every box centre, in place (site → px by
    ``georef``: the recording's frame)."""
    if scenario.lanes_path is None or tracks.empty:
        return
    polygons = site_lane_polygons(scenario)
    X, Y = georef.site_to_px(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    tracks["lane_id"] = lane_id_at(polygons, X, Y).astype("int32")


def compare_conflicts_of(observed: pd.DataFrame, outcome: ReplayOutcome, scenario: Scenario,
                         step_frames: int) -> dict:
    """Observed vs simulated conflicts (:func:`citysim_twin.safety.compare`), both on the
    replay's step grid."""
    report = compare(resample_tracks(observed, step_frames), outcome.tracks, scenario, n_boot=200)
    return {"available": True, "report": report}

