"""The ``signals infer`` job: a site's signal states inferred from its observed trajectories.

Reads the recording (``--data`` or the site's sample), finds the stop lines of the incoming
approach lanes (lane polygons + ``[lanes]`` roles), infers each segment's eight-movement log
(:mod:`citysim_twin.signal_inference`) and writes into ``<out>/<site>/``, as one output set:

* ``<Name>-NN-signal-inferred.csv``: the CitySim interval CSV (official layout; ``build
  --signal-log`` reads it), unknown states written as ``r``;
* ``<Name>-NN-signal-inferred-confidence.csv``: the same rows, a confidence in [0, 1] per
  movement (0 = unknown);
* ``signals_report.json`` (last): ``intervals`` (every inferred green), ``seconds``, and, when
  the recording carries its true log (the synthetic samples), ``onset_within_2s_fraction`` and
  ``state_agreement`` (:mod:`citysim_twin.signal_inference.scoring`).
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet, atomic_write_text, sha256_bytes
from citysim_twin.io.citysim import find_recording
from citysim_twin.io.lanes import lane_polygons_cached
from citysim_twin.io.signals import (
    SignalLog,
    SignalSource,
    format_signal_csv,
    read_signals,
    write_signal_log,
)
from citysim_twin.io.signals.segments import merged_segment_log, read_segment_logs
from citysim_twin.paths import cache_dir
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.georef import RecordingRead, read_recording, recording_entry
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import Scenario, SignalFormat
from citysim_twin.signal_inference import (
    InferenceSettings,
    SegmentInference,
    StopLine,
    confidence_csv,
    incoming_stop_lines,
    infer_segment,
    score,
)
from citysim_twin.signal_inference.scoring import ONSET_TOLERANCE_S

log = logging.getLogger(__name__)

__all__ = ["InferenceSettings", "SignalsInferJob", "SignalsInferResult", "infer_signals"]

REPORT_JSON = "signals_report.json"
INFERRED_SUFFIX = "-signal-inferred.csv"
CONFIDENCE_SUFFIX = "-signal-inferred-confidence.csv"


@dataclass(frozen=True)
class SignalsInferJob:
    """``site``; ``data``: the recording (default: the site's sample); ``out``: output root;
    ``settings``: the timing assumptions (yellow, all-red, drive-off lag …)."""

    site: str
    data: str | Path | None = None
    out: Path = Path("out")
    settings: InferenceSettings = field(default_factory=InferenceSettings)


@dataclass
class SignalsInferResult(JobResult):
    """``report`` = ``signals_report.json``; ``segments`` the inference of each segment;
    ``folder`` the site folder."""

    segments: list[SegmentInference] = field(default_factory=list)
    folder: Path = field(default_factory=Path)


def check_site(scenario: Scenario) -> tuple[SignalFormat, Path]:
    """(signal format, lane polygon file) of a site the inference can work on: signalised, with
    a ``[signals]`` section and lane polygons; else ``UserInputError``."""
    where = str(scenario.path)
    if not scenario.signalized or scenario.signal_format is None:
        raise UserInputError(f"{where}: site '{scenario.name}' has no traffic signals "
                             "([site] signalized = true and a [signals] section are needed)")
    if scenario.lanes_path is None or not Path(scenario.lanes_path).is_file():
        raise UserInputError(f"{where}: site '{scenario.name}' has no lane polygon file "
                             "([lanes] file): the stop lines come from the approach lanes")
    return scenario.signal_format, Path(scenario.lanes_path)


def site_stop_lines(scenario: Scenario, recording: RecordingRead,
                    lanes_file: Path) -> dict[int, StopLine]:
    """Stop lines of the incoming approach lanes in the recording's site frame."""
    georef = recording.georef
    polygons = {}
    for i, poly in enumerate(lane_polygons_cached(lanes_file)):
        x, y = georef.px_to_site(poly[:, 0], poly[:, 1])
        polygons[i] = np.column_stack([x, y])
    roles = lane_roles(scenario)
    approach = [i for i in polygons if roles.role(i) == "approach"]
    anchor = scenario.georeference.anchor_px if scenario.georeference is not None else None
    if anchor is None:
        w, h = scenario.frame_size_px
        anchor = (w / 2.0, h / 2.0)
    cx, cy = georef.px_to_site(anchor[0], anchor[1])
    lines = incoming_stop_lines(recording.tracks, polygons, approach, (float(cx), float(cy)),
                                georef)
    if not lines:
        raise UserInputError(f"{recording.label}: no vehicle drives towards the junction on an "
                             f"approach lane of {lanes_file}; nothing to infer from")
    return lines


def segment_names(recording: RecordingRead, scenario: Scenario) -> list[str]:
    """The trajectory file stem of each segment (``IntersectionA-01``)."""
    if recording.path.is_dir():
        files = list(find_recording(recording.path, scenario).trajectory_files)
    else:
        files = [recording.path]
    return [f.name.split(".")[0] for f in files]


def true_logs(recording: RecordingRead, scenario: Scenario) -> list[SignalLog | None]:
    """The recording's own signal log per segment, when it has one (the synthetic samples)."""
    return [None if s is None else s.log
            for s in read_segment_logs(recording.path, scenario, recording.tracks)]


def merged_log_file(merged: SignalLog, first_name: str) -> Path:
    """Where a merged recording log is written for the build to read and hash (the cache;
    named after its first segment's log and its content)."""
    text = format_signal_csv(merged)
    stem = first_name.removesuffix(".csv")
    path = cache_dir() / "recording_signals" / (
        f"{stem}-merged-{sha256_bytes(text.encode())[:12]}.csv")
    if not path.is_file():
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, text)
    return path


def build_signal_input(scenario: Scenario, recording: RecordingRead,
                       signal_format: str | None = None
                       ) -> tuple[Path | None, SignalSource | None]:
    """The traffic-light programme of ``build SITE --data`` (no ``--signal-log``): the
    recording's own segment logs (:func:`~citysim_twin.io.signals.segments.read_segment_logs`,
    each on its segment's clock) when it has any: merged into one when they follow each other
    on one clock (:func:`~citysim_twin.io.signals.segments.merged_segment_log`), else the
    longest of them (the most cycles for the fixed-time and actuated plans; ties: the first
    segment), the others named. Without one, the site's bundled log (read as ``signal_format``), said
    so. Returns (file, source
    with notes for ``build_report.json`` ``signal_input``); (None, None) when neither."""
    logs = [s for s in read_segment_logs(recording.path, scenario, recording.tracks)
            if s is not None]
    merged = merged_segment_log(logs)
    if merged is not None:
        path = merged_log_file(merged, logs[0].path.name)
        how = (f"the recording's {len(logs)} segment logs merged on one clock "
               f"({merged.source}, frames {merged.span_frames[0]:.0f}-"
               f"{merged.span_frames[1]:.0f}) as {path.name}; replays use each segment's own")
        log.info("build %s: traffic lights from the recording's signal logs: %s",
                 scenario.name, how)
        notes: dict = {
            "programme_from": "recording signal logs, merged", "how": how, "segment": None,
            "merged_file": str(path),
            "clock_shift_frames": {str(s.segment): s.clock_shift_frames for s in logs},
            "recording_logs": [s.path.name for s in logs]}
        return path, SignalSource(merged, "citysim", notes)
    if logs:
        chosen = max(logs, key=lambda s: (round(s.log.span_frames[1] - s.log.span_frames[0]),
                                          -s.segment))  # whole frames: rounded durations tie
        how = (f"segment {chosen.segment}'s log {chosen.path.name}, the longest of the "
               f"recording's {len(logs)} segment log(s); replays use each segment's own")
        log.info("build %s: traffic lights from the recording's signal log: %s", scenario.name,
                 how)
        notes = {"programme_from": "recording signal log", "how": how,
                 "segment": chosen.segment, "clock_shift_frames": chosen.clock_shift_frames,
                 "recording_logs": [s.path.name for s in logs]}
        return chosen.path, SignalSource(chosen.log, "citysim", notes)
    if not scenario.signalized or not scenario.build.signal_log:
        return None, None
    bundled = scenario.resolve(scenario.build.signal_log)
    label = " (SYNTHETIC)" if "synthetic" in bundled.name.lower() else ""
    log.warning("build %s: %s has no signal log of its own; the traffic lights follow the "
                "site's bundled log %s%s", scenario.name, recording.label, bundled.name, label)
    if bundled.suffix.lower() == ".xml":  # a tlLogic is read against the net's links
        return bundled, None
    source = read_signals(bundled, scenario.signal_format, fps=scenario.fps,
                          format_name=signal_format)
    notes = {"programme_from": f"site's bundled log{label}",
             "how": f"{recording.label} has no signal log of its own", "recording_logs": []}
    return bundled, replace(source, notes=source.notes | notes)


def infer_signals(job: SignalsInferJob) -> SignalsInferResult:
    """Infer, score (when a true log is known) and write; see the module docstring."""
    t0 = time.perf_counter()
    scenario = load_site(job.site)
    signal_format, lanes_file = check_site(scenario)
    out_dir = site_folder(job.out, scenario.name)
    recording = read_recording(scenario, job.data)
    stop_lines = site_stop_lines(scenario, recording, lanes_file)
    names = segment_names(recording, scenario)
    truths = true_logs(recording, scenario)
    movements = tuple(signal_format.movements)
    segments: list[SegmentInference] = []
    entries: list[dict] = []
    errors: list[tuple[str, float, float]] = []
    agree_cells = 0.0
    cells = 0
    for seg, tracks in recording.tracks.groupby("segment", sort=True):
        name = names[int(seg)] if int(seg) < len(names) else f"segment-{int(seg):02d}"
        inferred = infer_segment(tracks, stop_lines, recording.georef, movements, scenario.fps,
                                 job.settings, source=f"{name} inferred from trajectories")
        segments.append(inferred)
        entry = {"segment": int(seg), "name": name, **inferred.describe()}
        truth = truths[int(seg)] if int(seg) < len(truths) else None
        if truth is not None:
            s = score(inferred.log, truth, inferred.movements_with_traffic(), inferred.frame_span)
            entry["score"] = s.describe() | {"true_log": truth.source}
            errors += s.onset_errors_s
            n = inferred.frame_span[1] - inferred.frame_span[0]
            if np.isfinite(s.state_agreement):
                agree_cells += s.state_agreement * n
                cells += n
        entries.append(entry)

    report: dict = {
        "site": scenario.name,
        "source": recording.label,
        "synthetic": bool(recording.tracks.attrs.get("synthetic", False)),
        "method": "stop-line crossings and queue discharge of the observed vehicles; "
                  "greens bounded by conflicting movements (signal_inference)",
        "settings": job.settings.describe(),
        "stop_lines": {str(k): {"approach": v.approach, "s0_m": round(v.s0, 3)}
                       for k, v in sorted(stop_lines.items())},
        "georeference": recording_entry(recording),
        "intervals": [dict(g, segment=e["segment"]) for e in entries for g in e["greens"]],
        "segments": entries,
        "true_program_known": bool(errors) or cells > 0,
    }
    if report["true_program_known"]:
        within = [e <= ONSET_TOLERANCE_S for _, _, e in errors]
        report["onset_within_2s_fraction"] = float(np.mean(within)) if within else None
        report["state_agreement"] = agree_cells / cells if cells else None

    with OutputSet(out_dir, "signals", last=[REPORT_JSON]) as outputs:
        staged: dict[str, Path] = {}
        for entry, inferred in zip(entries, segments, strict=True):
            name = entry["name"]
            csv_path = write_signal_log(outputs.path / f"{name}{INFERRED_SUFFIX}", inferred.log)
            conf_path = outputs.path / f"{name}{CONFIDENCE_SUFFIX}"
            conf_path.write_text(confidence_csv(inferred.log, inferred.confidence),
                                 encoding="utf-8")
            entry["files"] = [csv_path.name, conf_path.name]
            staged[f"{name}_signal"] = csv_path
            staged[f"{name}_confidence"] = conf_path
        report["seconds"] = time.perf_counter() - t0
        report_path = outputs.path / REPORT_JSON
        report_path.write_text(json.dumps(report, indent=2, sort_keys=True) + "\n",
                               encoding="utf-8")
        staged["report"] = report_path
    paths = {role: outputs.final(p) for role, p in staged.items()}
    log.info("signals infer %s: %d segment(s) in %.1f s", scenario.name, len(segments),
             report["seconds"])
    return SignalsInferResult(report, paths, segments=segments, folder=out_dir)
