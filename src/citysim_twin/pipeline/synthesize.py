"""The ``synthesize`` job: a SYNTHETIC CitySim-format recording of a site, made in SUMO."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

from citysim_twin.errors import UserInputError
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.recordings import standard_sample_dir
from citysim_twin.synth.config import load_synth_config, parse_noise
from citysim_twin.synth.synthesize import synthesize as synthesize_recording


@dataclass(frozen=True)
class SynthesizeJob:
    """``minutes``/``seed``/``demand_scale`` None = the scenario's; ``noise``: ``default``,
    ``off`` or a box-centre σ [m]; ``out`` None = the per-user cache (``<cache>/samples/<site>/``,
    where other jobs find their default data), else ``out/<site>/``; ``compress``: ``.csv.gz``."""

    site: str
    out: Path | None = None
    minutes: float | None = None
    seed: int | None = None
    noise: str = "default"
    demand_scale: float | None = None
    compress: bool = True

    def check(self) -> None:
        """Refuse impossible options before any work (messages name the option)."""
        if self.minutes is not None and not (0 < self.minutes < math.inf):
            raise UserInputError(f"--minutes must be positive (the duration must be > 0 "
                                 f"minutes), got {self.minutes}")
        if self.demand_scale is not None and not (0 < self.demand_scale < math.inf):
            raise UserInputError(f"--demand-scale must be positive (a finite factor > 0), got "
                                 f"{self.demand_scale}")


@dataclass
class SynthesizeResult(JobResult):
    """``report`` = ``metadata.json``; ``folder`` = the recording; ``seconds`` = wall time [s]."""

    folder: Path = Path()
    seconds: float = 0.0


def synthesize(job: SynthesizeJob) -> SynthesizeResult:
    """Simulate the site and write its recording, ground truth and metadata; see the job."""
    job.check()
    scenario = load_site(job.site)
    noise = parse_noise(job.noise, load_synth_config(scenario).noise)
    out = standard_sample_dir(scenario) if job.out is None else site_folder(job.out, scenario.name)
    t0 = time.perf_counter()
    meta = synthesize_recording(scenario, out, minutes=job.minutes, seed=job.seed, noise=noise,
                                demand_scale=job.demand_scale, compress=job.compress)
    outputs = {"recording": out, "metadata.json": out / "metadata.json",
               "ground_truth.json": out / "ground_truth.json"}
    return SynthesizeResult(meta, outputs, folder=out, seconds=time.perf_counter() - t0)
