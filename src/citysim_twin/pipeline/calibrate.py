"""The ``calibrate`` job: car-following parameters from a recording's leader–follower pairs."""

from __future__ import annotations

import logging
from dataclasses import dataclass, replace
from pathlib import Path

from citysim_twin.calibration.executors import check_executor_options
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.pairs import PairOptions
from citysim_twin.calibration.run import CalibrationConfig
from citysim_twin.calibration.run import calibrate as calibrate_tracks
from citysim_twin.calibration.truth import load_truth
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.georef import read_recording, recording_entry

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CalibrateJob:
    """What ``citysim-twin calibrate`` takes (see its ``--help``): ``model`` (idm/eidm/krauss),
    ``backend``, ``min_duration`` [s] of an episode, ``speed_weight`` of the objective,
    ``val_fraction`` held out, ``max_pairs`` subset, ``seed``; ``scheduler`` (Dask address) or
    ``workers`` (local pool); outputs in ``out/<site>/``."""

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
    scenario = load_site(job.site)
    site_dir = site_folder(job.out, scenario.name)
    recording = read_recording(scenario, job.data)
    log.info("calibrate %s (%s): %s", scenario.name, config.model, recording.label)
    truth = load_truth(recording.path, {f.segment: f.path for f in recording.read.files})
    with OutputSet(site_dir, "calibrate", last=["calibration_report.json"]) as staged:
        report = calibrate_tracks(
            scenario, config, tracks=recording.tracks, truth=truth, out_dir=job.out,
            scheduler=job.scheduler, workers=job.workers, recording=recording.path,
            report_extra={"georeference": recording_entry(recording)}, staging=staged.path,
        )
    files = report["files"]
    outputs = {"calibration_report.json": site_dir / "calibration_report.json",
               files["vtypes"]: site_dir / files["vtypes"],
               files["pairs_table"]: site_dir / files["pairs_table"]}
    outputs |= {Path(p).name: site_dir / p for p in files["plots"]}
    return JobResult(report, outputs)
