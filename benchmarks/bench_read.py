"""Benchmark: read a 1,000,000-row CitySim CSV into canonical tracks.

Generates a synthetic 48-column CitySim CSV (Intersection A, real lane polygons, Lat/Lon) in a
temporary folder, then times, each in a fresh subprocess (clean peak RSS, imports not timed):

* ``baseline`` — the same job written the straightforward way: pandas ``read_csv`` (default C
  engine, all columns), per-column conversion to the canonical table (feet → m, course → heading,
  mph → m/s, per-track median length/width, sort), then the same checks and fits as the reader
  (NaN rows, duplicates, laneId by matplotlib point-in-polygon per lane, pixel scale, WGS84 fit);
* ``baseline_minimal`` — only the pandas read and conversion, no checks (reported, not judged);
* ``reader`` — ``citysim_twin.io.citysim.read_tracks(..., use_cache=False)``: polars parse of
  the used columns, full validation, laneId polygon check, scale and WGS84 fits;
* ``reader_first`` — the same with the cache on and empty (includes writing the cache entry);
* ``reload`` — the same call again: served from the Parquet cache.

The modes run through the shared harness (:mod:`harness`): ``--repeat`` rounds (default 5, at
least 5 for a verdict), the order reversed every other round so that a load spike hits every
mode. Reported per mode: best and median wall time, CPU time and peak RSS; for every ratio
``<mode>/reader``: best / best, median / median and the median of the per-round ratios; the load
average before and after; the versions. Targets: baseline / reader ≥ 2.5 (median of the
per-round ratios, the harness's verdict); reader ≤ 1.5 s, reload ≤ 0.3 s and peak RSS ≤ 1.5 GB
on the best runs (``absolute_targets_met``: absolute times only hold on an unloaded machine).
Prints one JSON object; exit code 1 when a target is missed. Usage:
``python benchmarks/bench_read.py [--rows N] [--keep DIR] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from harness import Bench, Seconds

TARGETS = {"reader_s": 1.5, "speedup": 2.5, "reload_s": 0.3, "peak_rss_mb": 1536.0}
MIN_REPEAT = 5
SITE = "intersection_a"
MODES = ("baseline", "baseline_minimal", "reader", "reader_first", "reload")
READER_MODES = ("reader", "reader_first", "reload")


def generate(path: Path, rows: int, seed: int = 7) -> None:
    """Synthetic CitySim CSV: vehicles on straight lines through the junction, frame-major."""
    import numpy as np
    import pandas as pd

    from citysim_twin import tracks as tr
    from citysim_twin.io.citysim_writer import citysim_table, write_citysim_csv
    from citysim_twin.io.lanes import load_lane_polygons
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario(SITE)
    rng = np.random.default_rng(seed)
    frames_per_car = 500
    n_cars = -(-rows // frames_per_car)
    car = np.repeat(np.arange(1, n_cars + 1), frames_per_car)[:rows]
    k = np.tile(np.arange(frames_per_car), n_cars)[:rows]
    start = rng.integers(0, 108_000 - frames_per_car, n_cars)[car - 1]  # within 60 min
    heading = rng.uniform(-np.pi, np.pi, n_cars)[car - 1]
    speed = rng.uniform(2.0, 9.0, n_cars)[car - 1]
    w, h = scenario.frame_size_px
    cx, cy = scenario.georef.px_to_site(w / 2, h / 2)
    s = speed * (k - frames_per_car / 2) / scenario.fps
    noise = rng.normal(0.0, 0.05, (2, rows))
    df = pd.DataFrame({
        "t": (start + k) / scenario.fps,
        "frame": start + k,
        "car_id": car,
        "x": cx + rng.uniform(-20, 20, n_cars)[car - 1] + s * np.cos(heading) + noise[0],
        "y": cy + rng.uniform(-20, 20, n_cars)[car - 1] + s * np.sin(heading) + noise[1],
        "heading": heading + rng.normal(0.0, 0.01, rows),
        "speed": speed + rng.normal(0.0, 0.2, rows),
        "length": rng.uniform(4.0, 5.5, n_cars)[car - 1],
        "width": rng.uniform(1.7, 2.1, n_cars)[car - 1],
    })
    df = tr.conform(df)
    polygons = load_lane_polygons(scenario.lanes_path)
    write_citysim_csv(path, citysim_table(df, scenario.georef, polygons))


def baseline_convert(path: str):
    """pandas default C engine (all columns) + straightforward per-column conversion."""
    import numpy as np
    import pandas as pd

    from citysim_twin import tracks as tr
    from citysim_twin.units import FT_TO_M, MPH_TO_MS

    raw = pd.read_csv(path)
    out = pd.DataFrame()
    out["frame"] = raw["frameNum"]
    out["t"] = raw["frameNum"] / 30.0
    out["car_id"] = raw["carId"]
    out["x"] = raw["carCenterXft"] * FT_TO_M
    out["y"] = -raw["carCenterYft"] * FT_TO_M
    out["heading"] = np.radians(-raw["course"])
    out["heading"] = np.arctan2(np.sin(out["heading"]), np.cos(out["heading"]))
    out["speed"] = raw["speed"] * MPH_TO_MS
    for i in range(1, 5):
        out[f"c{i}x"] = raw[f"boundingBox{i}Xft"] * FT_TO_M
        out[f"c{i}y"] = -raw[f"boundingBox{i}Yft"] * FT_TO_M
    out["lane_id"] = raw["laneId"]
    out["length"] = np.hypot(out["c1x"] - out["c2x"], out["c1y"] - out["c2y"])
    out["width"] = np.hypot(out["c1x"] - out["c4x"], out["c1y"] - out["c4y"])
    out["length"] = out.groupby("car_id")["length"].transform("median")
    out["width"] = out.groupby("car_id")["width"].transform("median")
    return raw, tr.conform(out)


def baseline_minimal(path: str) -> int:
    """Read + convert only (no validation): the floor of what a baseline does."""
    return len(baseline_convert(path)[1])


def baseline(path: str) -> int:
    """The same job as the reader, written the straightforward way: read + convert, then the
    same checks and fits (NaN rows, duplicates, laneId by matplotlib point-in-polygon per lane,
    pixel scale, WGS84 similarity on all rows)."""
    import numpy as np
    from matplotlib.path import Path as MplPath

    from citysim_twin.geo import fit_ft_per_px
    from citysim_twin.io.lanes import load_lane_polygons
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario(SITE)
    raw, out = baseline_convert(path)
    raw = raw.dropna(subset=["frameNum", "carId", "carCenterXft", "carCenterYft", "speed", "course"])
    if raw.duplicated(["carId", "frameNum"]).any():
        raise ValueError("duplicate rows")
    lane = np.full(len(raw), -1)
    centre = np.c_[np.trunc(raw["carCenterX"]), np.trunc(raw["carCenterY"])]
    for i, poly in enumerate(load_lane_polygons(scenario.lanes_path)):
        lane[MplPath(poly).contains_points(centre)] = i
    agreement = float((lane == raw["laneId"].to_numpy()).mean())
    k, _ = fit_ft_per_px(np.r_[raw["carCenterX"], raw["carCenterY"]],
                         np.r_[raw["carCenterXft"], raw["carCenterYft"]])
    x, y = raw["carCenterXft"] * 0.3048, -raw["carCenterYft"] * 0.3048
    scenario.georef.fitted_to_wgs84(x, y, raw["carCenterLon"], raw["carCenterLat"])
    return len(out) if agreement >= 0 and k > 0 else -1


def reader(path: str, use_cache: bool) -> int:
    from citysim_twin.io.citysim import read_tracks
    from citysim_twin.scenario import load_scenario

    df, _ = read_tracks(path, load_scenario(SITE), use_cache=use_cache)
    return len(df)


def _peak_rss_mb() -> float:
    """This process's own peak RSS [MB]: VmHWM (Linux), which starts afresh at exec, unlike
    ``ru_maxrss``, which a child inherits from the parent that generated the CSV."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _child(mode: str, path: str) -> None:
    """Run one measurement in this (fresh) process and print JSON."""
    import matplotlib.path  # noqa: F401 - imports are not part of the timing
    import pandas  # noqa: F401
    import polars  # noqa: F401
    import pyarrow.csv  # noqa: F401

    import citysim_twin.io.citysim  # noqa: F401

    t0 = time.perf_counter()
    cpu0 = time.process_time()
    if mode == "baseline":
        n = baseline(path)
    elif mode == "baseline_minimal":
        n = baseline_minimal(path)
    else:
        n = reader(path, use_cache=mode != "reader")
    elapsed = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    print(json.dumps({"mode": mode, "rows": n, "seconds": elapsed, "cpu_seconds": cpu,
                      "peak_rss_mb": _peak_rss_mb()}))


def _run_child(mode: str, path: Path, env: dict) -> dict:
    out = subprocess.run(
        [sys.executable, __file__, "--child", mode, str(path)],
        check=True, capture_output=True, text=True, env=env,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def _sides(csv: Path, env: dict, runs: dict[str, list[dict]]) -> dict[str, Callable[[], Seconds]]:
    """One harness side per mode: a fresh child process, its own wall time as the sample."""
    cache_tracks = Path(env["CITYSIM_TWIN_CACHE"]) / "tracks"

    def side(mode: str) -> Callable[[], Seconds]:
        def run() -> Seconds:
            if mode == "reader_first":
                shutil.rmtree(cache_tracks, ignore_errors=True)
            elif mode == "reload" and not cache_tracks.is_dir():
                _run_child("reader_first", csv, env)  # reload needs the entry (reversed round)
            child = _run_child(mode, csv, env)
            runs[mode].append(child)
            return Seconds(child["seconds"])
        return run

    # the reader is the harness's reference: ratios are "<mode>/reader" = mode's time / reader's
    order = ("reader",) + tuple(m for m in MODES if m != "reader")
    return {m: side(m) for m in order}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", type=int, default=1_000_000)
    parser.add_argument("--keep", type=Path, help="generate into (or reuse) this folder")
    parser.add_argument("--repeat", type=int, default=MIN_REPEAT,
                        help=f"rounds of every mode (at least {MIN_REPEAT} for a verdict)")
    parser.add_argument("--child", nargs=2, metavar=("MODE", "PATH"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        _child(*args.child)
        return 0

    with tempfile.TemporaryDirectory(prefix="bench_read_") as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        csv = folder / f"IntersectionA-bench-{args.rows}.csv"
        t0 = time.perf_counter()
        if not csv.is_file():
            generate(csv, args.rows)
        gen_s = time.perf_counter() - t0
        csv_mb = round(csv.stat().st_size / 1e6, 1)
        env = dict(os.environ, CITYSIM_TWIN_CACHE=str(Path(tmp) / "cache"))
        _run_child("reader", csv, env)  # warm the OS page cache and imports once
        bench = Bench("read", target={"baseline/reader": TARGETS["speedup"]})
        runs: dict[str, list[dict]] = {m: [] for m in MODES}
        times = bench.alternate(_sides(csv, env, runs), repeats=args.repeat)

    result = bench.result(times, reference="reader")
    best = {m: result["sides"][m]["best_s"] for m in MODES}
    peak = max(max(r["peak_rss_mb"] for r in runs[m]) for m in READER_MODES)
    met = {
        "reader_s": best["reader"] <= TARGETS["reader_s"],
        "reload_s": best["reload"] <= TARGETS["reload_s"],
        "peak_rss_mb": peak <= TARGETS["peak_rss_mb"],
        "repeat": args.repeat >= MIN_REPEAT,
    }
    extra = {
        "rows": args.rows, "csv_mb": csv_mb, "generate_s": round(gen_s, 2),
        "cpu_s_of_best": {m: round(min(rs, key=lambda r: r["seconds"])["cpu_seconds"], 2)
                          for m, rs in runs.items()},
        "peak_rss_mb": {m: round(max(r["peak_rss_mb"] for r in rs), 1) for m, rs in runs.items()},
        "targets": TARGETS, "absolute_targets_met": met,
    }
    code = bench.print({"read": result}, extra=extra)
    return code if all(met.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
