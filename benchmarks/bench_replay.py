"""Exact replay: citysim-twin (libsumo, and the same pipeline through TraCI) vs SUMO's fcd-replay device.

All sides replay the same recording (the bundled intersection_a sample — a SYNTHETIC recording —
or ``--data``) on the same built network with its signal program, at the same 0.1 s step:

* ``ours``: read the CitySim CSV (plain, no cache), resample, map-match, replay through libsumo
  (moveToXY with full routes and lane hints), write ``replay_tracks.parquet`` — in this process;
* ``ours_traci``: exactly the same pipeline with SUMO driven through TraCI (a ``sumo`` process
  and a socket) instead of libsumo — what a user gets who cannot use libsumo (e.g. sumo-gui);
  run in a child process (``CITYSIM_TWIN_SUMO_BACKEND=traci``), timed inside it;
* ``native``: the recording converted to an FCD file (front bumper, angle, lane, lanePos, speed,
  6 decimals; one vType per vehicle for its length and width — conversion *not* timed), then
  ``sumo --device.fcd-replay.file F --insertion-checks none --fcd-output OUT --precision 6``,
  timed from launch to exit (SUMO parses its FCD input itself).

``--insertion-checks none``: with SUMO's default checks the device inserts vehicles late when
the recorded gaps are below SUMO's safe gaps, then replays them that late. Clock: the FCD input
of observation step s is written at ``s·dt + time_shift`` (the replay engine's clock: + 0.1 s
when the data start at t = 0), and the device's output at time t shows the input of time t, so
:func:`native_result` pairs t with step ``round((t − time_shift) / dt)``; a fidelity scan over
constant lags must find its best at lag 0 (reported). Both sides' fidelity comes from ONE
function, the package's :func:`citysim_twin.replay.metrics.exact_fidelity` (box-centre error
against the observation, lane agreement with the map-matched lane), fed with each side's poses
per observation row.

Sides alternate (harness, ≥ 5 rounds). Targets (median of per-round ratios): the whole pipeline
at most 1.43× the device's replay of a ready FCD file (``native/ours`` ≥ 0.7), libsumo faster
than TraCI (``ours_traci/ours`` ≥ 1.5). ``ratio_both_from_recording`` adds the (untimed above)
recording → FCD conversion, which needs the same map matching, to the device's time.
Prints JSON. Usage: ``python benchmarks/bench_replay.py [--data DIR] [--repeats N]``.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pandas as pd
from harness import Bench, Seconds

from citysim_twin.io.citysim import read_tracks
from citysim_twin.network import ensure_network
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.replay.engine import ReplayEngine, ReplayResult
from citysim_twin.replay.mapmatch import LaneIndex, match_tracks
from citysim_twin.replay.metrics import exact_fidelity
from citysim_twin.replay.plan import EXACT, ReplayPlan, build_plan, resample_tracks
from citysim_twin.replay.run import ReplayOptions, replay_tracks, write_outputs
from citysim_twin.scenario import load_scenario
from citysim_twin.sumo.session import sumo_binary

BACKEND_ENV = "CITYSIM_TWIN_SUMO_BACKEND"
TARGETS = {"native/ours": 0.7, "ours_traci/ours": 1.5}
PACKAGE_ADDS = [
    "reads CitySim CSV/Parquet directly (the device needs an FCD file with SUMO lanes and "
    "lane positions, i.e. the map matching done beforehand)",
    "map matching of every sample to SUMO lanes and full routes per vehicle",
    "model and hybrid modes (recorded vehicles driven by SUMO's car-following models)",
    "the recorded signal log in sync with the data clock (time shift of the first step)",
    "replay_report.json (fidelity, lanes, lost vehicles) and replay_tracks.parquet",
]


def plain_copy(source: Path, dest: Path) -> Path:
    """``source`` (file or folder) copied to ``dest`` with every ``*.gz`` decompressed."""
    files = [source] if source.is_file() else sorted(p for p in source.rglob("*") if p.is_file())
    for f in files:
        rel = Path(f.name) if source.is_file() else f.relative_to(source)
        out = dest / (rel.with_suffix("") if f.suffix == ".gz" else rel)
        out.parent.mkdir(parents=True, exist_ok=True)
        if f.suffix == ".gz":
            with gzip.open(f, "rb") as src, open(out, "wb") as dst:
                shutil.copyfileobj(src, dst)
        else:
            shutil.copyfile(f, out)
    return dest / source.name if source.is_file() else dest


def write_fcd(plan: ReplayPlan, lane_ids, path: Path, vtypes: Path, time_shift: float) -> int:
    """The plan's exact rows as the device's FCD input (+ a vType file); returns the rows.

    Observation step s is written at time ``s·dt + time_shift`` (the replay engine's clock)."""
    lanes = np.asarray(lane_ids, dtype=object)
    dt = plan.step_length
    with open(vtypes, "w", encoding="utf-8") as fh:
        fh.write("<additional>\n")
        for v in plan.vehicles:
            fh.write(f'  <vType id="t{v.vid}" length="{v.length:.3f}" width="{v.width:.3f}"/>\n')
        fh.write("</additional>\n")
    obs = plan.obs[plan.obs["mode"] == EXACT]
    vid = [plan.vehicles[i].vid for i in plan.row_vehicle.tolist()]
    speed, lpos = obs["speed"].to_numpy(), obs["lane_pos"].to_numpy()
    with open(path, "w", encoding="utf-8") as fh:
        fh.write("<fcd-export>\n")
        for k in range(plan.n_steps):
            a, b = plan.step_start[k], plan.step_start[k + 1]
            if a == b:
                continue
            fh.write(f'  <timestep time="{(plan.begin_step + k) * dt + time_shift:.3f}">\n')
            for r in range(a, b):
                fh.write(
                    f'    <vehicle id="{vid[r]}" x="{plan.row_x[r]:.6f}" y="{plan.row_y[r]:.6f}" '
                    f'angle="{plan.row_angle[r]:.6f}" type="t{vid[r]}" speed="{speed[r]:.4f}" '
                    f'pos="{lpos[r]:.4f}" lane="{lanes[plan.row_lane[r]]}"/>\n'
                )
            fh.write("  </timestep>\n")
        fh.write("</fcd-export>\n")
    return len(plan.row_step)


def read_fcd_output(path: Path) -> pd.DataFrame:
    """SUMO FCD output → one row per (time, vehicle): t, vid, x, y (front bumper), angle, lane."""
    data = []
    t = 0.0
    for ev, el in ET.iterparse(path, events=("start", "end")):
        if ev == "start" and el.tag == "timestep":
            t = float(el.get("time", "0"))
        elif ev == "end" and el.tag == "vehicle":
            data.append((t, el.get("id"), float(el.get("x", "nan")), float(el.get("y", "nan")),
                         float(el.get("angle", "nan")), el.get("lane", "")))
            el.clear()
    return pd.DataFrame(data, columns=["t", "vid", "x", "y", "angle", "lane"])


def native_result(fcd: pd.DataFrame, plan: ReplayPlan, georef, time_shift: float,
                  lag: int = 0) -> ReplayResult:
    """The device's output as a :class:`ReplayResult` (poses per observation row).

    Output time t shows the input written for time t, i.e. observation step
    ``round((t − time_shift) / dt)`` — the input (and so the output) carries the replay clock's
    ``time_shift`` (one step, 0.1 s, when the data start at t = 0: SUMO cannot begin before 0).
    ``lag`` shifts the pairing for the lag scan."""
    dt = plan.step_length
    step = np.rint((fcd["t"].to_numpy() - time_shift) / dt).astype(np.int64) + lag
    key = pd.Series(np.arange(len(fcd)), index=pd.MultiIndex.from_arrays([fcd["vid"], step]))
    key = key[~key.index.duplicated()]
    vid = [plan.vehicles[i].vid for i in plan.row_vehicle.tolist()]
    rows = pd.MultiIndex.from_arrays([vid, plan.row_step.astype(np.int64)])
    found = key.reindex(rows).to_numpy()
    present = ~np.isnan(found)
    idx = np.where(present, found, 0).astype(np.int64)
    lanes = np.where(present, fcd["lane"].to_numpy(object)[idx], "")
    exact = [i for i, v in enumerate(plan.vehicles) if v.mode == EXACT]
    lost = {int(i) for i in np.unique(plan.row_vehicle[~present])} & set(exact)
    return ReplayResult(
        plan=plan, georef=georef, exact_present=present,
        exact_x=np.where(present, fcd["x"].to_numpy()[idx], np.nan),
        exact_y=np.where(present, fcd["y"].to_numpy()[idx], np.nan),
        exact_angle=np.where(present, fcd["angle"].to_numpy()[idx], np.nan),
        exact_speed=np.full(len(present), np.nan), exact_lane=list(lanes),
        model_rows=pd.DataFrame(), inserted_step={}, arrived_step={}, lost=lost, teleports=0,
        steps_run=plan.n_steps, wall_seconds=0.0, time_shift=time_shift,
    )


def fidelity_summary(res: ReplayResult) -> dict:
    """The figures compared in the table (from :func:`exact_fidelity`)."""
    fid = exact_fidelity(res)
    keys = ("position_error_p99_m", "position_error_max_m", "within_target_share",
            "lane_agreement", "exact_rows", "exact_rows_missing", "vehicles_lost")
    return {k: fid.get(k) for k in keys}


def child_traci(args) -> int:
    """Child process: the ``ours`` pipeline once, SUMO through TraCI; prints its wall/CPU time."""
    os.environ[BACKEND_ENV] = "traci"
    scenario = load_scenario(args.site)
    built = ensure_network(scenario)
    c0, w0 = time.process_time(), time.perf_counter()
    tracks, _ = read_tracks(Path(args.child_traci), scenario, use_cache=False)
    outcome = replay_tracks(tracks, built.net_file, built.georef,
                            ReplayOptions(mode="exact",
                                          additional=[built.tls_file] if built.tls_file else []),
                            fps=scenario.fps)
    with tempfile.TemporaryDirectory() as tmp:
        write_outputs(Path(tmp), outcome)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if "libsumo" in sys.modules:
        print(json.dumps({"error": f"{BACKEND_ENV}=traci was not honoured: libsumo was loaded"}))
        return 3
    rep = outcome.report
    print(json.dumps({"wall_s": wall, "cpu_s": cpu, "backend": "traci",
                      "position_error_p99_m": rep["position_error_p99_m"],
                      "lane_agreement": rep["lane_agreement"]}))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="intersection_a")
    ap.add_argument("--data", help="recording folder/file (default: bundled sample)")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds (≥ 5)")
    ap.add_argument("--no-traci", action="store_true", help="leave the TraCI side out")
    ap.add_argument("--child-traci", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child_traci:
        return child_traci(args)
    bench = Bench("replay", target={k: v for k, v in TARGETS.items()
                                    if not (args.no_traci and "traci" in k)})
    scenario = load_scenario(args.site)
    built = ensure_network(scenario)
    if args.data:
        source = Path(args.data)
    elif scenario.sample_dir is not None and scenario.sample_dir.is_dir():
        source = scenario.sample_dir
    else:
        source = resolve_recording(scenario)
    work = Path(tempfile.mkdtemp(prefix="bench_replay_"))
    fcd_in, vtypes, fcd_out = work / "input.fcd.xml", work / "vtypes.add.xml", work / "out.fcd.xml"
    recording = plain_copy(source, work / "recording")
    additional = [built.tls_file] if built.tls_file else []

    # not in the alternation: the plan (as the pipeline builds it), our own replay result for the
    # fidelity, and the device's FCD input (its conversion time is reported separately)
    w0 = time.perf_counter()
    tracks = resample_tracks(read_tracks(recording, scenario, use_cache=False)[0], 3)
    index = LaneIndex.from_net(built.net_file)
    matches, _ = match_tracks(tracks, built.georef, index)
    plan = build_plan(tracks, matches, index, built.georef, fps=scenario.fps, step_frames=3)
    conversion_s = time.perf_counter() - w0
    engine = ReplayEngine(plan, built.net_file, built.georef, additional=additional)
    engine.start()
    ours_result = engine.run()
    engine.close()
    shift = ours_result.time_shift
    w0 = time.perf_counter()
    rows = write_fcd(plan, index.lane_ids, fcd_in, vtypes, shift)
    conversion_s += time.perf_counter() - w0
    dt = plan.step_length
    begin = max(round(plan.data_begin_time - dt + shift, 3), 0.0)
    end = (plan.begin_step + plan.n_steps) * dt + shift + dt
    native_cmd = [
        sumo_binary(), "-n", str(built.net_file), "-a", ",".join(map(str, [vtypes, *additional])),
        "--step-length", repr(dt), "--begin", f"{begin:.3f}", "--end", f"{end:.3f}",
        "--device.fcd-replay.file", str(fcd_in), "--insertion-checks", "none",
        "--fcd-output", str(fcd_out), "--precision", "6",
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
        "--time-to-teleport", "-1", "--collision.action", "warn", "--seed", "42",
    ]
    extra: dict = {}

    def ours() -> Seconds:
        w0 = time.perf_counter()
        loaded, _ = read_tracks(recording, scenario, use_cache=False)
        outcome = replay_tracks(loaded, built.net_file, built.georef,
                                ReplayOptions(mode="exact", additional=additional),
                                fps=scenario.fps)
        write_outputs(work / "ours", outcome)
        extra["ours_report"] = outcome.report
        return Seconds(time.perf_counter() - w0)

    def native() -> Seconds:
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        proc = subprocess.run(native_cmd, capture_output=True, text=True)
        wall = time.perf_counter() - w0
        if proc.returncode != 0:
            raise RuntimeError(f"sumo failed: {proc.stderr[-2000:]}")
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        extra.setdefault("native_cpu_s", []).append(
            (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime))
        return Seconds(wall)

    def ours_traci() -> Seconds:
        cmd = [sys.executable, __file__, "--site", args.site, "--child-traci", str(recording)]
        proc = subprocess.run(cmd, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"TraCI run failed: {proc.stdout[-1000:]} {proc.stderr[-2000:]}")
        child = json.loads(proc.stdout.strip().splitlines()[-1])
        extra["ours_traci_fidelity"] = {k: child[k] for k in ("position_error_p99_m",
                                                              "lane_agreement")}
        return Seconds(child["wall_s"])

    sides = {"ours": ours, "native": native}
    if not args.no_traci:
        sides["ours_traci"] = ours_traci
    times = bench.alternate(sides, repeats=args.repeats)

    fcd = read_fcd_output(fcd_out)
    by_lag = {lag: fidelity_summary(native_result(fcd, plan, built.georef, shift, lag))
              for lag in range(-3, 4)}
    best_lag = min(by_lag, key=lambda k: by_lag[k]["position_error_p99_m"] or np.inf)
    fid_ours, fid_native = fidelity_summary(ours_result), by_lag[0]
    rep = extra["ours_report"]
    result = bench.result(times)
    ratio = result["ratios"]["native/ours"]["median_of_pairs"]
    summary_extra = {
        "recording": str(source),
        "synthetic": bool(rep.get("synthetic_input")),
        "vehicles": rep["vehicles_observed"],
        "vehicle_steps": rows,
        "sim_seconds": rep["sim_seconds"],
        "fidelity": {"ours": fid_ours, "native": fid_native,
                     "ours_traci": extra.get("ours_traci_fidelity"),
                     "function": "citysim_twin.replay.metrics.exact_fidelity (both sides)",
                     "native_best_lag_steps": best_lag,
                     "native_by_lag": {str(k): v["position_error_p99_m"] for k, v in by_lag.items()}},
        "native_cpu_s_median": float(np.median(extra["native_cpu_s"])),
        "recording_to_fcd_conversion_s": conversion_s,
        "ratio_both_from_recording": (result["sides"]["native"]["median_s"] + conversion_s)
        / result["sides"]["ours"]["median_s"],
        "ours_timings_s": rep["timings_s"],
        "vehicle_steps_per_s_median": {name: rows / s["median_s"]
                                       for name, s in result["sides"].items()},
        "equal": ("exact replay: both place every sample exactly (p99 box-centre error "
                  f"{fid_ours['position_error_p99_m']:.2g} m vs {fid_native['position_error_p99_m']:.2g} m, "
                  f"lanes {fid_ours['lane_agreement']:.4f} vs {fid_native['lane_agreement']:.4f}) "
                  f"at about the same speed (device time / ours = {ratio:.2f}); the device calls "
                  "the same moveToXY inside SUMO's step"),
        "package_adds": PACKAGE_ADDS,
        "native_command": " ".join(",".join(Path(part).name if os.sep in part else part
                                            for part in c.split(",")) for c in native_cmd),
    }
    shutil.rmtree(work, ignore_errors=True)
    return bench.print({"wall": result}, summary_extra)


if __name__ == "__main__":
    sys.exit(main())
