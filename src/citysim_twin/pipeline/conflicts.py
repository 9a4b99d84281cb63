"""The ``conflicts`` job: TTC / PET / DRAC events of one recording or track file, or the
comparison of two (``compare``)."""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet
from citysim_twin.pipeline.common import JobResult, load_site_or_net, needs_scenario, site_folder
from citysim_twin.pipeline.georef import read_recording, read_track_file, recording_entry
from citysim_twin.pipeline.lanes import recording_lanes
from citysim_twin.safety.analysis import (
    REPORT_JSON,
    ConflictAnalysis,
    ConflictParams,
    analyse_conflicts,
    write_conflict_outputs,
)
from citysim_twin.safety.comparison import ComparisonResult, compare_sources

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ConflictsJob:
    """``data`` (recording) or ``tracks`` (one file) or neither (the site's default recording);
    ``compare``: (A observed, B simulated), each a track file, recording or conflicts output
    folder. Thresholds ``ttc``/``pet`` [s], sampling ``step`` [s]; ``bootstrap`` resamples and
    ``seed`` of a comparison. Outputs: ``out/<site>/`` (comparison: ``out/<site>/compare/``),
    staged and swapped in as one set, the report last (:class:`citysim_twin.fileio.OutputSet`)."""

    site: str
    out: Path = Path("out")
    data: str | Path | None = None
    tracks: str | Path | None = None
    compare: tuple[str, str] | None = None
    ttc: tuple[float, ...] = (1.5, 3.0, 5.0)
    pet: tuple[float, ...] = (1.0, 2.5, 5.0)
    step: float = 0.1
    bootstrap: int = 1000
    seed: int = 0

    def params(self) -> ConflictParams:
        """The analysis parameters (validated; messages name the CLI option)."""
        for name, values in (("--ttc", self.ttc), ("--pet", self.pet)):
            if any(not (v > 0) for v in values):
                raise UserInputError(f"{name}: thresholds must be positive seconds, got {list(values)}")
        if not (0 < self.step <= 1.0):
            raise UserInputError(f"--step: must be in (0, 1] s, got {self.step}")
        return ConflictParams(ttc_thresholds_s=tuple(sorted(self.ttc)),
                              pet_thresholds_s=tuple(sorted(self.pet)), step_s=self.step)


@dataclass
class ConflictsResult(JobResult):
    """``report`` = ``conflicts_report.json`` (or the comparison report); ``analysis`` or
    ``comparison`` (with ``compare``); ``folder`` the output folder; ``seconds`` the analysis
    and writing time [s]."""

    analysis: ConflictAnalysis | None = None
    comparison: ComparisonResult | None = None
    folder: Path = Path()
    seconds: float = 0.0


def conflicts(job: ConflictsJob) -> ConflictsResult:
    """Analyse (or compare) conflicts and write the outputs; see :class:`ConflictsJob`."""
    params = job.params()
    scenario = load_site_or_net(job.site, job.out, None)
    needs_scenario(scenario, "conflicts (a recording)")
    out_dir = site_folder(job.out, scenario.name)
    if job.compare:
        folder = out_dir / "compare"
        comparison = compare_sources(job.compare[0], job.compare[1], scenario, params, folder,
                                     n_boot=job.bootstrap, seed=job.seed)
        return ConflictsResult(comparison.report, dict(comparison.paths), comparison=comparison,
                               folder=folder)
    if job.tracks is not None:
        recording = read_track_file(scenario, job.tracks)
    else:
        recording = read_recording(scenario, job.data)
    log.info("conflicts %s: %s (%s georeference)", scenario.name, recording.label,
             recording.georef_source)
    t0 = time.perf_counter()
    tracks, lane_scenario, lanes = (recording_lanes(scenario, recording, out=job.out)
                                    if job.tracks is None else (recording.tracks, scenario, {}))
    analysis = analyse_conflicts(tracks, lane_scenario, params, label=recording.label)
    analysis.report["georeference"] = recording_entry(recording)
    analysis.report |= lanes
    with OutputSet(out_dir, "conflicts", last=[REPORT_JSON]) as outputs:
        staged = write_conflict_outputs(analysis, outputs.path)
    paths = {role: outputs.final(path) for role, path in staged.items()}
    seconds = time.perf_counter() - t0
    return ConflictsResult(analysis.report, paths, analysis=analysis, folder=out_dir,
                           seconds=seconds)
