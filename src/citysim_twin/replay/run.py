"""One replay run end to end: match → plan → libsumo replay per segment → report → outputs.

:func:`replay_tracks` is what the CLI, the tests and the benchmark call. It replays every
segment (recording file) of a canonical track table in its own simulation (segments have their
own clocks), pools the metrics, and returns a :class:`ReplayOutcome`. :func:`write_outputs`
writes ``replay_tracks.parquet``, ``replay_report.json``, ``replay_vehicles.csv`` (and the FCD
file) into ``<out>/<site>/`` so that an interrupted run leaves no partial file: everything is
produced in a hidden temporary folder and renamed into place at the end.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import write_json
from citysim_twin.geo import Georeference
from citysim_twin.replay import metrics as replay_metrics
from citysim_twin.replay.engine import ReplayEngine
from citysim_twin.replay.mapmatch import (
    LaneIndex,
    MatchOptions,
    MatchReport,
    match_tracks,
)
from citysim_twin.replay.plan import build_plan, resample_tracks, step_length_s

log = logging.getLogger(__name__)

EXACT_TARGETS = {"position_error_p99_m": replay_metrics.FIDELITY_TARGET_M, "lane_agreement": 0.995}
"""Fidelity targets of exact replay (plus zero vehicles lost and zero teleports)."""


@dataclass
class ReplayOptions:
    """What to replay and how (see ``citysim-twin replay --help``)."""

    mode: str = "exact"  # "exact" | "model"
    simulate_ids: set[int] = field(default_factory=set)  # track ids driven by the model (hybrid)
    step_frames: int = 3
    vtypes_file: Path | None = None
    additional: Sequence[Path] = ()
    segment_additional: dict[int, Sequence[Path]] = field(default_factory=dict)
    """extra additional files of one segment only (e.g. its own signal programme)"""
    fcd_file: Path | None = None
    gui: bool = False
    seed: int = 42
    match: MatchOptions = field(default_factory=MatchOptions)


@dataclass
class ReplayOutcome:
    """Report (``replay_report.json``), simulated tracks and the per-vehicle table."""

    report: dict
    tracks: pd.DataFrame
    vehicles: pd.DataFrame
    fcd_files: list[Path] = field(default_factory=list)


def replay_tracks(
    tracks: pd.DataFrame,
    net_file: str | Path,
    georef: Georeference,
    options: ReplayOptions,
    *,
    fps: float = 30.0,
    advance: Callable[[int], None] | None = None,
    on_total: Callable[[int], None] | None = None,
) -> ReplayOutcome:
    """Replay a canonical track table on ``net_file`` (``georef`` maps site → SUMO coords).

    ``advance(n)`` is called per simulated step, ``on_total(n)`` once per segment with its
    number of observed steps (progress bars).
    """
    wall0 = time.perf_counter()
    if options.mode not in ("exact", "model"):
        raise UserInputError(f"--mode must be 'exact' or 'model', got '{options.mode}'")
    dt = step_length_s(options.step_frames, fps)
    if tracks.empty:
        raise UserInputError("the recording holds no track rows; nothing to replay")
    observed = int(tracks["track_id"].nunique())
    synthetic = bool(tracks.attrs.get("synthetic", False))
    t_res = time.perf_counter()
    tracks = resample_tracks(tracks, options.step_frames)
    timings = {"resample_s": time.perf_counter() - t_res}
    too_short = observed - int(tracks["track_id"].nunique())  # no sample on the step grid
    t_index = time.perf_counter()
    index = LaneIndex.from_net(net_file)
    timings["index_s"] = time.perf_counter() - t_index
    t_match = time.perf_counter()
    matches, mreport = match_tracks(tracks, georef, index, options.match)
    timings["match_s"] = time.perf_counter() - t_match
    additional = [Path(a) for a in options.additional if a]
    if options.vtypes_file is not None:
        additional.append(Path(options.vtypes_file))
    results, sims, fcds = [], [], []
    t_sim = time.perf_counter()
    for seg, sub in tracks.groupby("segment", sort=True):
        seg_matches = {k: v for k, v in matches.items() if k in set(sub["track_id"].unique())}
        if not any(m.ok for m in seg_matches.values()):
            log.warning("segment %s: no vehicle matched; skipped", seg)
            continue
        plan = build_plan(
            sub, seg_matches, index, georef, fps=fps, step_frames=options.step_frames,
            model_ids=options.simulate_ids, all_model=options.mode == "model",
        )
        if on_total is not None:
            on_total(plan.n_steps)
        fcd = None
        if options.fcd_file is not None:
            fcd = Path(options.fcd_file)
            if tracks["segment"].nunique() > 1:
                fcd = fcd.with_name(f"{fcd.stem}.seg{int(seg)}{fcd.suffix}")
            fcds.append(fcd)
        extra = [Path(a) for a in options.segment_additional.get(int(seg), ())]
        engine = ReplayEngine(plan, net_file, georef, additional=additional + extra, fcd_file=fcd,
                              gui=options.gui, seed=options.seed)
        engine.start()
        try:
            res = engine.run(advance)
        finally:
            engine.close()
        results.append(res)
        sims.append(replay_metrics.simulated_tracks(res))
    timings["simulate_s"] = time.perf_counter() - t_sim
    if not results:
        raise UserInputError("no observed vehicle could be matched to the network; nothing to replay")
    sim = pd.concat(sims, ignore_index=True) if len(sims) > 1 else sims[0]
    report, vehicles = _report(results, mreport, options, observed, synthetic)
    report["vehicles_without_grid_sample"] = too_short
    wall = time.perf_counter() - wall0
    sim_seconds = float(sum(r.steps_run for r in results) * dt)
    report.update(
        sim_seconds=sim_seconds,
        wall_seconds=wall,
        realtime_factor=sim_seconds / wall if wall > 0 else None,
        step_length_s=dt,
        step_frames=options.step_frames,
        timings_s=timings | {"replay_loop_s": sum(r.wall_seconds for r in results)},
        vehicle_steps=int(sum(r.exact_present.sum() for r in results)
                          + sum(len(r.model_rows) for r in results)),
        time_shift_s=[r.time_shift for r in results],
    )
    report["vehicle_steps_per_s"] = report["vehicle_steps"] / wall if wall > 0 else None
    return ReplayOutcome(report=report, tracks=sim, vehicles=vehicles, fcd_files=fcds)


def _report(results, mreport: MatchReport, options: ReplayOptions, observed: int,
            synthetic: bool) -> tuple[dict, pd.DataFrame]:
    """Pool per-segment metrics into the replay report (contract keys first)."""
    mode = options.mode
    if mode == "exact" and options.simulate_ids:
        mode = "hybrid"
    exact = [replay_metrics.exact_fidelity(r) for r in results]
    model = [replay_metrics.model_metrics(r) for r in results]
    planned = sum(len(r.plan.vehicles) for r in results)
    model_tables = [t for _, t in model if len(t)]
    vehicles = pd.concat(model_tables, ignore_index=True) if model_tables else pd.DataFrame()
    lost = sum(e["vehicles_lost"] for e in exact)
    inserted_model = sum(s.get("model_vehicles_inserted", 0) for s, _ in model)
    n_exact = sum(sum(1 for v in r.plan.vehicles if v.mode == "exact") for r in results)
    report: dict = {
        "mode": mode,
        "vehicles_observed": observed,
        "vehicles_replayed": int(n_exact - lost + inserted_model),
        "vehicles_lost": int(lost),
        "teleports": int(sum(r.teleports for r in results)),
        "vehicles_unmatched": len(mreport.unmatched),
        "vehicles_planned": planned,
        "vehicles_refused_by_sumo": {k: v for r in results for k, v in r.refused.items()},
        "matching": mreport.describe(),
        "synthetic_input": synthetic,
    }
    rows = [e for e in exact if e.get("position_error_p99_m") is not None]
    if rows:
        w = np.array([e["exact_rows"] - e["exact_rows_missing"] for e in rows], float)
        report["position_error_p99_m"] = float(max(e["position_error_p99_m"] for e in rows))
        report["position_error_max_m"] = float(max(e["position_error_max_m"] for e in rows))
        report["within_target_share"] = float(
            sum(e["within_target_share"] * e["exact_rows"] for e in rows)
            / sum(e["exact_rows"] for e in rows))
        report["lane_agreement"] = float(np.average([e["lane_agreement"] for e in rows], weights=w))
        for key in ("lane_agreement_normal_edges", "lane_agreement_junctions"):
            vals = [(e[key], wi) for e, wi in zip(rows, w) if e.get(key) is not None]
            report[key] = (float(np.average([v for v, _ in vals], weights=[x for _, x in vals]))
                           if vals else None)
    else:
        report["position_error_p99_m"] = None
        report["lane_agreement"] = None
    if mode in ("model", "hybrid"):
        report.update(_pool_model([s for s, _ in model if s], vehicles))
    if mode in ("exact", "hybrid"):
        met = (
            report["position_error_p99_m"] is not None
            and report["position_error_p99_m"] <= EXACT_TARGETS["position_error_p99_m"]
            and report["lane_agreement"] >= EXACT_TARGETS["lane_agreement"]
            and report["vehicles_lost"] == 0
            and report["teleports"] == 0
        )
        report["targets"] = EXACT_TARGETS | {"vehicles_lost": 0, "teleports": 0, "met": bool(met)}
    return report, vehicles


def _pool_model(summaries: list[dict], vehicles: pd.DataFrame) -> dict:
    """Model-driven aggregates over all segments."""
    out: dict = {"travel_time_mae_s": None, "speed_rmse_mps": None}
    if vehicles.empty:
        return out
    if "travel_time_error_s" in vehicles:
        err = vehicles["travel_time_error_s"].dropna().abs()
        out["travel_time_mae_s"] = float(err.mean()) if len(err) else None
    if "speed_rmse_mps" in vehicles:
        # pooled over vehicles (each vehicle's RMSE weighted equally)
        r = vehicles["speed_rmse_mps"].dropna()
        out["speed_rmse_mps"] = float(np.sqrt((r**2).mean())) if len(r) else None
    out["model_vehicles"] = int(sum(s["model_vehicles"] for s in summaries))
    out["model_vehicles_completed"] = int(sum(s["model_vehicles_completed"] for s in summaries))
    if "insertion_delay_s" in vehicles:
        d = vehicles["insertion_delay_s"].dropna().to_numpy()
        out["insertion_delay_s"] = replay_metrics._quantiles(d)
    out["headway_s"] = summaries[0]["headway_s"] if len(summaries) == 1 else {
        "per_segment": [s["headway_s"] for s in summaries]
    }
    return out


# ---------------------------------------------------------------------------------------------
# outputs
def write_outputs(out_dir: str | Path, outcome: ReplayOutcome, staged: Path | None = None) -> list[Path]:
    """Write the outputs of a run into ``out_dir`` (files renamed into place at the end)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = staged or Path(tempfile.mkdtemp(prefix=".replay.", suffix=".tmp", dir=out_dir))
    try:
        tracks = outcome.tracks.copy()
        tracks.attrs = {}
        tracks.to_parquet(tmp / "replay_tracks.parquet", index=False)
        files = ["replay_tracks.parquet"]
        if not outcome.vehicles.empty:
            outcome.vehicles.sort_values("track_id").to_csv(
                tmp / "replay_vehicles.csv", index=False, float_format="%.6g"
            )
            files.append("replay_vehicles.csv")
        for f in outcome.fcd_files:
            if f.is_file() and f.parent.resolve() != tmp.resolve():
                shutil.move(str(f), tmp / f.name)
            if (tmp / f.name).is_file():
                files.append(f.name)
        write_json(tmp / "replay_report.json", outcome.report)
        files.append("replay_report.json")  # last: its presence means the run completed
        final = []
        for name in files:
            os.replace(tmp / name, out_dir / name)
            final.append(out_dir / name)
        return final
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
