"""The ``sweep`` job: many model-driven replays of one recording under the levels of a spec,
each followed by the conflict analysis of its simulated tracks (:mod:`citysim_twin.sweep`).

Recipe: check the options and the spec (before any run) → read the recording and its network
(:func:`citysim_twin.pipeline.georef.network_for`) → cut the tracks to the spec's
``duration_s`` → write every level's files and make the run tasks
(:func:`citysim_twin.sweep.run.prepare_runs`) → analyse the observed tracks (the reference) →
run the tasks on Dask or in this process, streaming rows into ``<out>/<site>/sweep_runs.parquet``
(:func:`citysim_twin.sweep.runner.run_tasks`; an interrupted sweep resumes) → plots,
``sweep_report.html`` and ``sweep_report.json`` (last).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from citysim_twin.calibration.executors import CONNECT_TIMEOUT_S, check_executor_options
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import OutputSet, write_json
from citysim_twin.pipeline.common import JobResult, load_site, site_folder
from citysim_twin.pipeline.georef import network_for, read_recording
from citysim_twin.replay.plan import resample_tracks, step_length_s
from citysim_twin.safety.analysis import ConflictParams, analyse_conflicts
from citysim_twin.sweep.report import build_report, write_plots, write_report_html
from citysim_twin.sweep.run import conflict_columns, prepare_runs
from citysim_twin.sweep.runner import TABLE, Executor, OnProgress, SweepOutcome, run_tasks
from citysim_twin.sweep.spec import SweepSpec, load_spec

log = logging.getLogger(__name__)

REPORT_JSON = "sweep_report.json"
REPORT_HTML = "sweep_report.html"
PLOTS_DIR = "sweep_plots"
WORK_DIR = "sweep_work"


@dataclass(frozen=True)
class SweepJob:
    """What ``citysim-twin sweep`` takes: ``spec`` the SWEEP.toml; ``scheduler`` a running Dask
    scheduler (else a ``LocalCluster`` of ``workers`` processes); ``executor`` ``dask`` or
    ``serial`` (this process: tests, benchmarks)."""

    site: str
    spec: Path
    out: Path = Path("out")
    data: str | Path | None = None
    network: str | Path | None = None
    scheduler: str | None = None
    workers: int = 2
    executor: str = "dask"


@dataclass
class SweepResult(JobResult):
    """``report`` = ``sweep_report.json``; ``table`` the rows of ``sweep_runs.parquet``."""

    table: pd.DataFrame | None = None
    sweep: SweepOutcome | None = None
    spec: SweepSpec | None = None


def check_sweep_job(job: SweepJob) -> None:
    """Refuse impossible options before any work (messages name the option)."""
    if job.executor not in ("dask", "serial"):
        raise UserInputError(f"sweep executor must be 'dask' or 'serial', got {job.executor!r}")
    check_executor_options(job.scheduler, job.workers)


def sweep(job: SweepJob, on_progress: OnProgress | None = None) -> SweepResult:
    """Run the sweep of ``job.spec`` on ``job.site``; see :class:`SweepJob`."""
    check_sweep_job(job)
    scenario = load_site(job.site)
    out_dir = site_folder(job.out, scenario.name)
    movements = tuple(scenario.signal_format.movements) if scenario.signal_format else ()
    spec = load_spec(job.spec, movements=movements)
    step_length_s(spec.step_frames, scenario.fps)
    recording = read_recording(scenario, job.data)
    framed = network_for(scenario, recording, job.network)
    built = framed.built
    tracks = recording.tracks
    if spec.duration_s is not None:
        t0 = tracks.groupby("segment")["t"].transform("min")
        tracks = tracks[tracks["t"] - t0 <= spec.duration_s].reset_index(drop=True)
        tracks.attrs = dict(recording.tracks.attrs)
    if tracks.empty:
        raise UserInputError(f"{recording.path}: no track rows within duration_s")
    params = ConflictParams()
    out_dir.mkdir(parents=True, exist_ok=True)
    work = out_dir / WORK_DIR
    tasks, facts = prepare_runs(spec, scenario, built.net_file, built.georef, built.tls_file,
                                recording.path, tracks, work, out_dir, params)
    observed = observed_reference(tracks, scenario, params, spec.step_frames)
    log.info("sweep %s on %s: %d runs (%s)", spec.name, scenario.name, len(tasks),
             ", ".join(f"{f} × {len(spec.factors[f].levels)}" for f in spec.varied) or "one level")
    executor = Executor(job.executor, job.workers, job.scheduler, CONNECT_TIMEOUT_S)
    outcome = run_tasks(tasks, out_dir / TABLE, executor, on_progress=on_progress)
    report = build_report(outcome.table, spec, observed, {
        "site": scenario.name,
        "recording": str(recording.path),
        "synthetic_input": bool(recording.tracks.attrs.get("synthetic", False)),
        "network": str(built.net_file),
        "georeference": framed.entry,
        "executor": outcome.executor,
        "levels": facts,
        "execution": execution_facts(outcome),
    })
    # the report set (plots, html, json last) is staged and swapped in at once: a failure
    # while writing it leaves the previous report as it was (the table is streamed apart)
    with OutputSet(out_dir, "sweep", last=[REPORT_JSON], stale=[PLOTS_DIR]) as staged:
        plots = write_plots(report, staged.path / PLOTS_DIR)
        write_report_html(staged.path / REPORT_HTML, report, PLOTS_DIR, plots)
        report["files"] = {"table": TABLE, "html": REPORT_HTML,
                           "plots": [f"{PLOTS_DIR}/{p}" for p in plots]}
        write_json(staged.path / REPORT_JSON, report)
    outputs = {"table": out_dir / TABLE, "html": out_dir / REPORT_HTML,
               "report": out_dir / REPORT_JSON}
    return SweepResult(report, outputs, table=outcome.table, sweep=outcome, spec=spec)


def observed_reference(tracks: pd.DataFrame, scenario, params: ConflictParams,
                       step_frames: int) -> dict:
    """Conflict counts of the observed tracks on the replay's step grid (same columns as a run)."""
    grid = resample_tracks(tracks, step_frames)
    analysis = analyse_conflicts(grid, scenario, params, label="observed")
    return {"source": str(tracks.attrs.get("source", "")),
            "synthetic": bool(tracks.attrs.get("synthetic", False)),
            "columns": {"vehicles_demand": int(tracks["track_id"].nunique())}
            | conflict_columns(analysis.report)}


def execution_facts(outcome: SweepOutcome) -> dict:
    """Wall time, throughput, retries and per-worker peak memory of this invocation."""
    by_worker: dict[str, float] = {}
    for m in outcome.runs:
        by_worker[m["worker"]] = max(by_worker.get(m["worker"], 0.0), m["peak_rss_mb"])
    walls = [m["wall_s"] for m in outcome.runs]
    return {"executor": outcome.executor, "runs_executed": outcome.ran,
            "runs_resumed": outcome.resumed, "runs_failed": outcome.failed,
            "retries": outcome.retried, "wall_s": outcome.wall_s,
            "runs_per_s": outcome.ran / outcome.wall_s if outcome.wall_s > 0 else None,
            "run_wall_s_mean": sum(walls) / len(walls) if walls else None,
            "peak_rss_mb_per_worker": by_worker}
