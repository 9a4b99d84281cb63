"""One sweep run: demand → model-driven replay → conflict analysis → one table row.

:func:`prepare_runs` (in the process that starts the sweep) writes every file the runs share —
the run-length track table, each signal level's program per segment, each vType level's file,
each AV level's vType — so that a bad level fails before any run, and gives every run a
:class:`RunTask` (small, picklable) with its :func:`run_hash`. :func:`run_one` executes a task
in any process (a Dask worker, a pool process or this one) and returns its row: plain values
only, the same row wherever it runs.
"""

from __future__ import annotations

import json
import logging
import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from citysim_twin import __version__
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import atomic_write_bytes, sha256_bytes, sha256_file
from citysim_twin.geo import Georeference
from citysim_twin.io.signals.segments import read_segment_logs
from citysim_twin.network.netxml import read_net
from citysim_twin.network.tls import site_link_mapping
from citysim_twin.replay.mapmatch import MatchOptions
from citysim_twin.replay.run import ReplayOptions, replay_tracks
from citysim_twin.safety.analysis import ConflictParams, analyse_conflicts, events_parquet_bytes
from citysim_twin.sweep import demand as dm
from citysim_twin.sweep.signals import write_program
from citysim_twin.sweep.spec import APPROACHES, FACTORS, Level, SweepSpec
from citysim_twin.sweep.vtypes import read_vtypes, write_av_vtype, write_bootstrap_draw

log = logging.getLogger(__name__)

RUN_COLUMNS = ("t", "frame", "segment", "track_id", "car_id", "x", "y", "heading", "speed",
               "length", "width", "lane_id", "vclass")
"""Columns of the observed tracks a run needs (box corners and the rest stay behind)."""
QUEUE_SPEED_MPS = 1.0
"""A vehicle slower than this [m/s] counts as queued on its approach."""


@dataclass(frozen=True)
class RunContext:
    """What every run of a sweep shares (files on a filesystem all workers see)."""

    scenario: Any  # citysim_twin.scenario.Scenario
    net_file: Path
    georef: Georeference
    tracks_file: Path  # the run-length observed tracks (Parquet)
    fps: float
    step_frames: int
    movements: tuple[str, ...]  # observed movements (NBL, …): the per-movement columns
    conflict: ConflictParams = ConflictParams()


@dataclass(frozen=True)
class RunTask:
    """One run: its place in the design, levels, seed and the files it loads."""

    run_id: int
    run_hash: str
    seed: int
    levels: dict[str, str]  # factor → level name
    context: RunContext
    segment_additional: dict[int, tuple[Path, ...]] = field(default_factory=dict)
    vtypes_file: Path | None = None
    av_file: Path | None = None
    av_vtype_id: str = "AV"
    av_share: float = 0.0
    demand_scale: dict[str, float] = field(default_factory=dict)
    shift_max_s: float = 30.0


def _level_files(spec: SweepSpec, ctx: RunContext, recording: Path, tls_file: Path | None,
                 out_dir: Path, defaults_dir: Path) -> dict[tuple[str, str], dict]:
    """Write each level's files; {(factor, level): {key: value}} for the tasks."""
    scenario = ctx.scenario
    observed = pd.read_parquet(ctx.tracks_file, columns=["segment", "frame"])
    logs = read_segment_logs(recording, scenario, observed) if tls_file else []
    segments = sorted(observed["segment"].unique())
    files: dict[tuple[str, str], dict] = {}
    net = read_net(ctx.net_file)
    for lv in spec.factors["signal"].levels:
        changed = set(lv.settings) - {"program"} or lv.settings.get("program") != "recorded"
        per_seg: dict[int, tuple[Path, ...]] = {}
        facts = []
        for seg in segments:
            seg_log = logs[int(seg)] if int(seg) < len(logs) else None
            if seg_log is None:
                if changed or tls_file is None and lv.settings.get("program") != "recorded":
                    raise UserInputError(f"{spec.path}: key '{lv.key}': segment {seg} of the "
                                         "recording has no signal log to derive this program from")
                if tls_file is not None:
                    per_seg[int(seg)] = (tls_file,)
                continue
            slog = seg_log.log  # on the segment's clock
            mapping = site_link_mapping(net, slog.movements, scenario, ctx.georef)
            out = out_dir / f"signal.{lv.name}.seg{int(seg)}.add.xml"
            facts.append(write_program(lv, slog, net, mapping, out,
                                       f"sweep level {lv.name} of {seg_log.path.name}")
                         | {"segment": int(seg)})
            per_seg[int(seg)] = (out,)
        files[("signal", lv.name)] = {"segment_additional": per_seg, "facts": facts}
    for lv in spec.factors["vtypes"].levels:
        source = lv.settings["source"]
        if source == "defaults":
            files[("vtypes", lv.name)] = {"vtypes_file": None}
            continue
        vfile = Path(lv.settings.get("file", defaults_dir / f"{scenario.name}.vtypes.add.xml"))
        if source == "calibrated":
            read_vtypes(vfile, f"{lv.key}.file")
            files[("vtypes", lv.name)] = {"vtypes_file": vfile}
        else:
            report = Path(lv.settings.get("calibration_report",
                                          defaults_dir / "calibration_report.json"))
            out = out_dir / f"vtypes.{lv.name}.add.xml"
            drawn = write_bootstrap_draw(vfile, report, lv.settings["draw"], out, lv.key)
            files[("vtypes", lv.name)] = {"vtypes_file": out, "facts": drawn}
    for lv in spec.factors["av_share"].levels:
        s = lv.settings
        av_file = None
        if s["share"] > 0:
            if "vtype_file" in s:
                root = read_vtypes(Path(s["vtype_file"]), f"{lv.key}.vtype_file")
                if s["vtype_id"] not in [v.get("id") for v in root.iter("vType")]:
                    raise UserInputError(f"{s['vtype_file']}: has no vType id "
                                         f"'{s['vtype_id']}' (spec key '{lv.key}.vtype_id')")
                av_file = Path(s["vtype_file"])
            else:
                av_file = out_dir / f"av.{lv.name}.add.xml"
                write_av_vtype(s["vtype_id"], s["vtype"], av_file)
        files[("av_share", lv.name)] = {"av_file": av_file}
    return files


def _file_hash(p: Path | None) -> str | None:
    return sha256_file(p) if p is not None else None


def run_hash(ctx: RunContext, levels: dict[str, Level], seed: int, files: dict) -> str:
    """Key of a run: code version, inputs (network, tracks), levels, seed and file contents."""
    blob = {
        "version": __version__, "site": ctx.scenario.name, "net": sha256_file(ctx.net_file),
        "tracks": sha256_file(ctx.tracks_file), "step_frames": ctx.step_frames, "seed": seed,
        "conflict": ctx.conflict.describe(),
        "levels": {f: {"name": lv.name, "settings": {k: str(v) if isinstance(v, Path) else v
                                                     for k, v in lv.settings.items()}}
                   for f, lv in levels.items()},
        "files": {k: _file_hash(v) if isinstance(v, Path) or v is None else
                  {s: [_file_hash(p) for p in ps] for s, ps in v.items()}
                  for k, v in files.items() if k != "facts"},
    }
    return sha256_bytes(json.dumps(blob, sort_keys=True, default=str).encode())[:16]


def prepare_runs(spec: SweepSpec, scenario, net_file: Path, georef: Georeference,
                 tls_file: Path | None, recording: Path, tracks: pd.DataFrame, work: Path,
                 defaults_dir: Path, conflict: ConflictParams | None = None
                 ) -> tuple[list[RunTask], dict]:
    """Write the shared files into ``work`` and make every run's task; (tasks, facts).

    ``tracks`` are the observed tracks (cut to the run duration); ``defaults_dir`` is where a
    vType level without ``file`` looks for ``<site>.vtypes.add.xml`` / ``calibration_report.json``.
    """
    conflict = conflict or ConflictParams()
    work.mkdir(parents=True, exist_ok=True)
    table = tracks[[c for c in RUN_COLUMNS if c in tracks]].copy()
    table.attrs = {}
    tracks_file = work / "sweep_tracks.parquet"
    atomic_write_bytes(tracks_file, events_parquet_bytes(table))
    moves = dm.vehicle_movements(tracks, georef)
    ctx = RunContext(scenario, Path(net_file), georef, tracks_file, float(scenario.fps),
                     spec.step_frames, tuple(sorted(moves["movement"].unique())), conflict)
    files = _level_files(spec, ctx, recording, tls_file, work, defaults_dir)
    tasks = []
    for point in spec.runs:
        sig = files[("signal", point.levels["signal"].name)]
        vt = files[("vtypes", point.levels["vtypes"].name)]
        av = files[("av_share", point.levels["av_share"].name)]
        used = {"segment_additional": sig["segment_additional"], "vtypes_file": vt["vtypes_file"],
                "av_file": av["av_file"]}
        dem = point.levels["demand"].settings
        avs = point.levels["av_share"].settings
        tasks.append(RunTask(
            run_id=point.run_id, run_hash=run_hash(ctx, point.levels, point.seed, used),
            seed=point.seed, levels={f: point.levels[f].name for f in FACTORS}, context=ctx,
            segment_additional=sig["segment_additional"], vtypes_file=vt["vtypes_file"],
            av_file=av["av_file"], av_vtype_id=avs.get("vtype_id", "AV"),
            av_share=float(avs["share"]), demand_scale=dict(dem["scale"]),
            shift_max_s=float(dem["shift_max_s"])))
    facts = {"movements": list(ctx.movements),
             "signal_programs": {lv: f.get("facts") for (fac, lv), f in files.items()
                                 if fac == "signal"},
             "vtype_draws": {lv: f["facts"] for (fac, lv), f in files.items()
                             if fac == "vtypes" and "facts" in f}}
    return tasks, facts


_CACHE: dict[str, tuple[pd.DataFrame, pd.DataFrame]] = {}
"""Per process: the run-length tracks and their movement table, by file (read once a worker)."""


def _observed(ctx: RunContext) -> tuple[pd.DataFrame, pd.DataFrame]:
    key = str(ctx.tracks_file)
    if key not in _CACHE:
        tracks = pd.read_parquet(ctx.tracks_file)
        tracks.attrs = {"site": ctx.scenario.name, "fps": ctx.fps, "frame": "site",
                        "source": "sweep", "synthetic": False}
        _CACHE.clear()
        _CACHE[key] = (tracks, dm.vehicle_movements(tracks, ctx.georef))
    return _CACHE[key]


def run_one(task: RunTask) -> dict:
    """Execute one run (in whatever process): its table row (see ``docs/sweep.md``)."""
    t0 = time.perf_counter()
    ctx = task.context
    tracks, moves = _observed(ctx)
    run_tracks, vehicles, copies, dropped = dm.apply_demand(
        tracks, moves, task.demand_scale, task.shift_max_s, task.seed, ctx.step_frames, ctx.fps)
    run_tracks, n_av = dm.assign_av(run_tracks, vehicles, task.av_share, task.av_vtype_id,
                                    task.seed)
    additional = [task.av_file] if task.av_file is not None else []
    options = ReplayOptions(mode="model", step_frames=ctx.step_frames,
                            vtypes_file=task.vtypes_file, additional=additional,
                            segment_additional={k: list(v) for k, v in
                                                task.segment_additional.items()},
                            seed=task.seed, match=MatchOptions())
    outcome = replay_tracks(run_tracks, ctx.net_file, ctx.georef, options, fps=ctx.fps)
    row: dict[str, Any] = {"run_id": task.run_id, "run_hash": task.run_hash,
                           "status": "ok", "error": "", "seed": task.seed} | dict(task.levels)
    row |= dm.DemandFacts(int(len(vehicles)), copies, dropped, n_av).row()
    row |= travel_metrics(outcome.vehicles, outcome.tracks, vehicles, ctx.movements)
    row |= queue_metrics(outcome.tracks, vehicles)
    analysis = analyse_conflicts(outcome.tracks, ctx.scenario, ctx.conflict,
                                 label=f"sweep run {task.run_id}")
    row |= conflict_columns(analysis.report)
    row["teleports"] = int(outcome.report.get("teleports", 0))
    log.debug("sweep run %d done in %.1f s", task.run_id, time.perf_counter() - t0)
    return row


def travel_metrics(sim: pd.DataFrame, sim_tracks: pd.DataFrame, vehicles: pd.DataFrame,
                   movements: tuple[str, ...]) -> dict:
    """Vehicles inserted/completed; mean travel time and delay [s], overall and per movement.

    Travel time of a completed vehicle = its insertion delay + its time in the simulation
    (first to last simulated sample); delay = travel time − its simulated path length / the
    free-flow speed of its movement (observed, :func:`citysim_twin.sweep.demand.vehicle_movements`).
    """
    out: dict[str, Any] = {}
    if sim.empty or "inserted" not in sim:
        sim = pd.DataFrame({"track_id": pd.Series([], dtype="int64"), "inserted": [],
                            "completed": [], "insertion_delay_s": []})
    g = sim_tracks.sort_values(["track_id", "frame"], kind="stable").groupby("track_id")
    step = pd.DataFrame({"t0": g["t"].min(), "t1": g["t"].max()})
    dx, dy = g["x"].diff().fillna(0.0), g["y"].diff().fillna(0.0)
    step["path_m"] = np.hypot(dx, dy).groupby(sim_tracks.loc[dx.index, "track_id"]).sum()
    t = sim.merge(vehicles[["track_id", "movement", "free_speed_mps"]], on="track_id", how="left")
    t = t.merge(step, left_on="track_id", right_index=True, how="left")
    completed = t.get("completed", pd.Series(False, index=t.index)).fillna(False).astype(bool)
    done = t[completed & t["t0"].notna()].copy()
    done["tt"] = done["t1"] - done["t0"] + done["insertion_delay_s"].fillna(0.0)
    done["delay"] = done["tt"] - done["path_m"] / done["free_speed_mps"]
    out["vehicles_inserted"] = int(t["inserted"].fillna(False).astype(bool).sum())
    out["vehicles_completed"] = int(len(done))
    out["travel_time_mean_s"] = float(done["tt"].mean()) if len(done) else math.nan
    out["delay_mean_s"] = float(done["delay"].mean()) if len(done) else math.nan
    for m in movements:
        sub = done[done["movement"] == m]
        out[f"completed_{m}"] = int(len(sub))
        out[f"travel_time_mean_s_{m}"] = float(sub["tt"].mean()) if len(sub) else math.nan
        out[f"delay_mean_s_{m}"] = float(sub["delay"].mean()) if len(sub) else math.nan
    return out


def queue_metrics(sim_tracks: pd.DataFrame, vehicles: pd.DataFrame) -> dict:
    """Queued vehicles (speed < :data:`QUEUE_SPEED_MPS`) per approach: maximum and time mean
    over the run's steps."""
    out: dict[str, Any] = {}
    app = sim_tracks["track_id"].map(vehicles.set_index("track_id")["approach"])
    frames = sim_tracks["frame"].to_numpy()
    n_steps = max(len(np.unique(frames)), 1)
    slow = sim_tracks["speed"].to_numpy(float) < QUEUE_SPEED_MPS
    for a in APPROACHES:
        sel = slow & (app.to_numpy() == a)
        counts = np.unique(frames[sel], return_counts=True)[1] if sel.any() else np.zeros(1, int)
        out[f"queue_max_veh_{a}"] = int(counts.max())
        out[f"queue_mean_veh_{a}"] = float(sel.sum() / n_steps)
    return out


def conflict_columns(report: dict) -> dict:
    """Flat conflict counts: ``conflicts_<measure>_<box|centre>_<threshold>`` overall and
    ``conflicts_<type>_<measure>_<variant>_<threshold>`` by event type."""
    out: dict[str, Any] = {"conflict_events": int(report["events"]),
                           "conflict_overlaps": int(report["overlaps"])}

    def flat(prefix: str, counts: dict) -> None:
        for measure in ("ttc", "pet", "drac"):
            for variant, by_thr in counts.get(measure, {}).items():
                for thr, n in by_thr.items():
                    out[f"{prefix}_{measure}_{variant}_{thr}"] = int(n)

    flat("conflicts", report["counts"])
    for etype, sub in sorted(report["by_type"].items()):
        out[f"conflicts_{etype}_events"] = int(sub["events"])
        flat(f"conflicts_{etype}", sub)
    return out
