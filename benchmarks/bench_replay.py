"""Benchmark: citysim-twin exact replay vs SUMO's native ``--device.fcd-replay.file``.

Both replay the same recording (the bundled intersection_a sample — a SYNTHETIC recording —
or ``--data``) on the same built network, at the same 0.1 s step:

* **ours**: read the CitySim CSV, resample, map-match, replay through libsumo (moveToXY with
  full routes and lane hints), write ``replay_tracks.parquet`` — all timed, in this process.
  The native device reads a plain (uncompressed) FCD file, so ours reads the recording as plain
  CSV too (the bundled sample is stored gzip-compressed; it is decompressed once, untimed, like
  the FCD conversion); ``ours_gzip_input`` times the same run on the compressed files;
* **native**: the recording converted to an FCD file (front bumper, angle, lane, lanePos, speed;
  one vType per vehicle for its own length and width — conversion *not* timed), then
  ``sumo --device.fcd-replay.file F --fcd-output OUT`` timed from launch to exit (SUMO parses
  the FCD file itself, which is its input parsing).

Fidelity of both is measured against the observation: box-centre error [m] (the native output's
best time lag is used, in its favour) and the share of samples on the map-matched lane.
Throughput is vehicle-steps per second of wall time (and of CPU time: the machine may be shared).
Runs alternate ours/native ``--repeat`` times; the best of each is reported. Prints JSON.
"""

from __future__ import annotations

import argparse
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

from citysim_twin.replay.metrics import FIDELITY_TARGET_M


def _plain_copy(source: Path, dest: Path) -> Path:
    """``source`` (file or folder) copied to ``dest`` with every ``*.gz`` decompressed."""
    import gzip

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


def _write_fcd(plan, index, path: Path, vtypes: Path, time_shift: float) -> int:
    """The plan's exact rows as an FCD file (+ a vType file); returns the number of rows."""
    lanes = np.asarray(index.lane_ids, dtype=object)
    dt = plan.step_length
    with open(vtypes, "w", encoding="utf-8") as fh:
        fh.write("<additional>\n")
        for v in plan.vehicles:
            fh.write(f'  <vType id="t{v.vid}" length="{v.length:.3f}" width="{v.width:.3f}"/>\n')
        fh.write("</additional>\n")
    obs = plan.obs
    vid = [plan.vehicles[i].vid for i in plan.row_vehicle.tolist()]
    speed = obs.loc[obs["mode"] == "exact", "speed"].to_numpy()
    lpos = obs.loc[obs["mode"] == "exact", "lane_pos"].to_numpy()
    with open(path, "w", encoding="utf-8") as fh:
        fh.write('<fcd-export>\n')
        for k in range(plan.n_steps):
            a, b = plan.step_start[k], plan.step_start[k + 1]
            if a == b:
                continue
            fh.write(f'  <timestep time="{(plan.begin_step + k) * dt + time_shift:.2f}">\n')
            for r in range(a, b):
                fh.write(
                    f'    <vehicle id="{vid[r]}" x="{plan.row_x[r]:.4f}" y="{plan.row_y[r]:.4f}" '
                    f'angle="{plan.row_angle[r]:.4f}" type="t{vid[r]}" speed="{speed[r]:.4f}" '
                    f'pos="{lpos[r]:.3f}" lane="{lanes[plan.row_lane[r]]}"/>\n'
                )
            fh.write("  </timestep>\n")
        fh.write("</fcd-export>\n")
    return len(plan.row_step)


def _native_fidelity(out_fcd: Path, plan, georef, lane_ids) -> dict:
    """Box-centre error and lane agreement of the native output against the plan (best lag)."""
    data = []
    t = None
    for ev, el in ET.iterparse(out_fcd, events=("start", "end")):
        if ev == "start" and el.tag == "timestep":
            t = float(el.get("time"))
        elif ev == "end" and el.tag == "vehicle":
            data.append((t, el.get("id"), float(el.get("x")), float(el.get("y")),
                         float(el.get("angle")), el.get("lane", "")))
            el.clear()
    if not data:
        return {"position_error_p99_m": None, "lane_agreement": None, "rows": 0}
    import pandas as pd

    nat = pd.DataFrame(data, columns=["t", "vid", "fx", "fy", "angle", "lane"])
    length = {v.vid: v.length for v in plan.vehicles}
    a = np.radians(nat["angle"].to_numpy())
    half = nat["vid"].map(length).to_numpy() * georef.scale / 2.0
    cx, cy = georef.sumo_to_site(nat["fx"] - half * np.sin(a), nat["fy"] - half * np.cos(a))
    nat = nat.assign(x=cx, y=cy, step=np.round(nat["t"] / plan.step_length).astype(np.int64))
    obs = plan.obs[plan.obs["mode"] == "exact"]
    obs = obs.assign(vid=obs["track_id"].astype(str),
                     hint=np.asarray(lane_ids, dtype=object)[obs["match_lane"].to_numpy()])
    by_lag = {}
    for lag in range(-10, 11):
        m = obs.merge(nat.assign(step=nat["step"] + lag), on=["vid", "step"], suffixes=("", "_n"))
        if m.empty:
            continue
        err = np.hypot(m["x"] - m["x_n"], m["y"] - m["y_n"])
        by_lag[lag] = {"rows": int(len(m)), "coverage": float(len(m) / len(obs)),
                       "within_target_share": float((err <= FIDELITY_TARGET_M).sum() / len(obs)),
                       "position_error_p99_m": float(np.percentile(err, 99)),
                       "position_error_p50_m": float(np.percentile(err, 50)),
                       "lane_agreement": float((m["hint"] == m["lane"]).mean())}
    best = min(by_lag, key=lambda k: by_lag[k]["position_error_p99_m"])
    # same clock (lag 0) is what a twin needs; the best constant lag is shown in its favour
    return by_lag.get(0, {}) | {"best_lag_steps": best, "at_best_lag": by_lag[best]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="intersection_a")
    ap.add_argument("--data", help="recording folder/file (default: bundled sample)")
    ap.add_argument("--duration", type=float, default=None, help="first S seconds only")
    ap.add_argument("--repeat", type=int, default=2)
    args = ap.parse_args(argv)

    from citysim_twin.io.citysim import read_tracks
    from citysim_twin.network import ensure_network
    from citysim_twin.recordings import resolve_recording
    from citysim_twin.replay.mapmatch import LaneIndex, match_tracks
    from citysim_twin.replay.plan import build_plan, resample_tracks
    from citysim_twin.replay.run import ReplayOptions, replay_tracks, write_outputs
    from citysim_twin.scenario import load_scenario
    from citysim_twin.sumo.session import sumo_binary

    scenario = load_scenario(args.site)
    built = ensure_network(scenario)
    if args.data:
        source = Path(args.data)
    elif scenario.sample_dir is not None and scenario.sample_dir.is_dir():
        source = scenario.sample_dir
    else:
        source = resolve_recording(scenario)
    work = Path(tempfile.mkdtemp(prefix="bench_replay_"))
    fcd_in, vtypes = work / "input.fcd.xml", work / "vtypes.add.xml"
    compressed = source
    source = _plain_copy(source, work / "recording")

    def load(use_cache: bool = False, src: Path | None = None):
        tracks, _ = read_tracks(src or source, scenario, use_cache=use_cache)
        if args.duration:
            tracks = tracks[tracks["t"] - tracks["t"].min() <= args.duration].reset_index(drop=True)
        return tracks

    def convert():
        """CitySim recording → FCD input of the native device (needs lanes: map matching)."""
        tracks = resample_tracks(load(), 3)
        index = LaneIndex.from_net(built.net_file)
        matches, _ = match_tracks(tracks, built.georef, index)
        plan = build_plan(tracks, matches, index, built.georef, fps=scenario.fps, step_frames=3)
        begin = plan.data_begin_time - plan.step_length
        shift = 0.0 if begin >= 0 else -begin
        rows = _write_fcd(plan, index, fcd_in, vtypes, shift)
        return plan, index, rows, begin, shift

    def ours(use_cache: bool, src: Path | None = None):
        c0, w0 = time.process_time(), time.perf_counter()
        outcome = replay_tracks(
            load(use_cache, src), built.net_file, built.georef,
            ReplayOptions(mode="exact", additional=[built.tls_file] if built.tls_file else []),
            fps=scenario.fps,
        )
        write_outputs(work / "ours", outcome)
        return {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0,
                "report": outcome.report}

    c0, w0 = time.process_time(), time.perf_counter()
    plan, index, rows, begin, shift = convert()
    conversion = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
    additional = [str(vtypes)] + ([str(built.tls_file)] if built.tls_file else [])
    native_cmd = [
        sumo_binary(), "-n", str(built.net_file), "-a", ",".join(additional),
        "--step-length", "0.1", "--begin", f"{max(begin, 0.0):.3f}",
        "--end", f"{(plan.begin_step + plan.n_steps) * plan.step_length + shift + 0.1:.3f}",
        "--device.fcd-replay.file", str(fcd_in), "--fcd-output", str(work / "native.fcd.xml"),
        "--no-step-log", "true", "--no-warnings", "true", "--duration-log.disable", "true",
        "--time-to-teleport", "-1", "--collision.action", "warn", "--seed", "42",
    ]
    load(use_cache=True)  # fill the parsed-track cache for the warm runs
    runs: dict[str, list] = {"ours": [], "ours_warm": [], "ours_gz": [], "native": []}
    for _ in range(args.repeat):  # interleaved, best of each
        runs["ours"].append(ours(use_cache=False))
        runs["ours_gz"].append(ours(use_cache=False, src=compressed))
        runs["ours_warm"].append(ours(use_cache=True))
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        w0 = time.perf_counter()
        proc = subprocess.run(native_cmd, capture_output=True, text=True)
        wall = time.perf_counter() - w0
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if proc.returncode != 0:
            print(proc.stderr[-2000:], file=sys.stderr)
            return 3
        runs["native"].append({"wall_s": wall,
                               "cpu_s": (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)})
    native_fid = _native_fidelity(work / "native.fcd.xml", plan, built.georef, index.lane_ids)
    best = {name: {"wall_s": min(r["wall_s"] for r in rs), "cpu_s": min(r["cpu_s"] for r in rs)}
            for name, rs in runs.items()}
    rep = runs["ours"][0]["report"]
    sim_s = rep["sim_seconds"]
    o, w, n, g = best["ours"], best["ours_warm"], best["native"], best["ours_gz"]
    nc = {k: n[k] + conversion[k] for k in n}

    def ratios(mine, theirs):
        return {"wall": theirs["wall_s"] / mine["wall_s"], "cpu": theirs["cpu_s"] / mine["cpu_s"]}

    summary = {
        "recording": str(compressed),
        "synthetic": bool(rep.get("synthetic_input")),
        "vehicles": rep["vehicles_observed"],
        "vehicle_steps": rows,
        "sim_seconds": sim_s,
        "ours": {
            **o, "vehicle_steps_per_s": rows / o["wall_s"],
            "vehicle_steps_per_cpu_s": rows / o["cpu_s"],
            "position_error_p99_m": rep["position_error_p99_m"],
            "lane_agreement": rep["lane_agreement"],
            "vehicles_lost": rep["vehicles_lost"], "teleports": rep["teleports"],
            "timings_s": rep["timings_s"],
            "note": "CitySim CSV parsed (no cache) + resample + match + replay + parquet",
        },
        "ours_gzip_input": {**g, "vehicle_steps_per_s": rows / g["wall_s"],
                            "note": "as ours, reading the gzip-compressed CSV"},
        "ours_warm_cache": {**w, "vehicle_steps_per_s": rows / w["wall_s"],
                            "note": "as ours, tracks from the parsed-track cache"},
        "native_fcd_replay": {
            **n, "vehicle_steps_per_s": rows / n["wall_s"],
            "vehicle_steps_per_cpu_s": rows / n["cpu_s"], **native_fid,
            "note": "sumo --device.fcd-replay.file (FCD parse + replay + FCD output)",
        },
        "recording_to_fcd_conversion": conversion,
        "throughput_ratio": ratios(o, n),
        "throughput_ratio_warm_cache": ratios(w, n),
        "throughput_ratio_gzip_input": ratios(g, n),
        "throughput_ratio_both_from_recording": ratios(o, nc),
        # what no input handling can beat: the native run against our replay loop alone
        "throughput_ceiling_loop_only": n["wall_s"] / min(r["report"]["timings_s"]["replay_loop_s"]
                                                          for r in runs["ours"]),
        # vehicle-steps reproduced within the 0.05 m fidelity target, per second of wall time
        "within_target_throughput_ratio": (
            (rep["within_target_share"] / o["wall_s"])
            / (native_fid["within_target_share"] / n["wall_s"])
        ) if native_fid.get("within_target_share") else None,
        "realtime_factor": {"wall": sim_s / o["wall_s"], "cpu": sim_s / o["cpu_s"]},
        "targets": {"throughput_ratio": 1.5, "realtime_factor": 20.0},
        "load_average": list(os.getloadavg()),
    }
    summary["met"] = {
        "throughput_ratio": summary["throughput_ratio"]["wall"] >= 1.5,
        "realtime_factor": summary["realtime_factor"]["wall"] >= 20.0,
    }
    shutil.rmtree(work, ignore_errors=True)
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0 if all(summary["met"].values()) else 1


if __name__ == "__main__":
    sys.exit(main())
