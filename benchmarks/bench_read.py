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

The modes run in rounds (``--repeat``, default 5, at least 5 for a verdict), alternating their
order every round (forwards, then backwards) so that a load spike hits every mode. Reported per
mode: best and median wall time, CPU time and peak RSS; for the ratio baseline / reader: best
(best / best), median (median / median) and the median of the per-round ratios; the load average
before and after; the versions of Python, numpy, polars, pandas and pyarrow. Targets (judged on
the best runs): reader ≤ 1.5 s, baseline / reader ≥ 2.5, reload ≤ 0.3 s, peak RSS ≤ 1.5 GB.
Prints one JSON object; exit code 1 when a target is missed. Usage:
``python benchmarks/bench_read.py [--rows N] [--keep DIR] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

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


def _versions() -> dict:
    import numpy
    import pandas
    import polars
    import pyarrow

    return {"python": platform.python_version(), "numpy": numpy.__version__,
            "polars": polars.__version__, "pandas": pandas.__version__,
            "pyarrow": pyarrow.__version__}


def _load_average() -> list[float]:
    return [round(v, 2) for v in os.getloadavg()]


def _rounds(csv: Path, env: dict, repeat: int) -> dict[str, list[dict]]:
    """``repeat`` rounds of every mode, the order reversed every other round."""
    runs: dict[str, list[dict]] = {m: [] for m in MODES}
    cache_tracks = Path(env["CITYSIM_TWIN_CACHE"]) / "tracks"
    for i in range(repeat):
        order = MODES if i % 2 == 0 else MODES[::-1]
        for m in order:
            if m == "reader_first":
                shutil.rmtree(cache_tracks, ignore_errors=True)
            elif m == "reload" and not cache_tracks.is_dir():
                _run_child("reader_first", csv, env)  # reload needs the entry (reversed round)
            runs[m].append(_run_child(m, csv, env))
    return runs


def _summary(runs: dict[str, list[dict]]) -> dict:
    seconds = {m: [r["seconds"] for r in rs] for m, rs in runs.items()}
    best = {m: min(s) for m, s in seconds.items()}
    median = {m: statistics.median(s) for m, s in seconds.items()}
    pairs = [b / r for b, r in zip(seconds["baseline"], seconds["reader"], strict=True)]
    pairs_min = [b / r for b, r in zip(seconds["baseline_minimal"], seconds["reader"], strict=True)]
    return {
        "seconds": {m: {"best": round(best[m], 3), "median": round(median[m], 3),
                        "runs": [round(s, 3) for s in seconds[m]]} for m in MODES},
        "cpu_s_of_best": {m: round(min(rs, key=lambda r: r["seconds"])["cpu_seconds"], 2)
                          for m, rs in runs.items()},
        "peak_rss_mb": {m: round(max(r["peak_rss_mb"] for r in rs), 1) for m, rs in runs.items()},
        "speedup": {"best": round(best["baseline"] / best["reader"], 2),
                    "median": round(median["baseline"] / median["reader"], 2),
                    "median_of_pairs": round(statistics.median(pairs), 2)},
        "speedup_vs_minimal": {"best": round(best["baseline_minimal"] / best["reader"], 2),
                               "median": round(median["baseline_minimal"] / median["reader"], 2),
                               "median_of_pairs": round(statistics.median(pairs_min), 2)},
    }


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
        load_before = _load_average()
        runs = _rounds(csv, env, args.repeat)
        load_after = _load_average()

    summary = {
        "rows": args.rows,
        "csv_mb": csv_mb,
        "generate_s": round(gen_s, 2),
        "repeat": args.repeat,
        **_summary(runs),
        "load_average_before": load_before,
        "load_average_after": load_after,
        "cores": os.cpu_count(),
        "versions": _versions(),
        "targets": TARGETS,
    }
    best = {m: summary["seconds"][m]["best"] for m in MODES}
    peak = max(summary["peak_rss_mb"][m] for m in READER_MODES)
    met = {
        "reader_s": best["reader"] <= TARGETS["reader_s"],
        "speedup": summary["speedup"]["best"] >= TARGETS["speedup"],
        "reload_s": best["reload"] <= TARGETS["reload_s"],
        "peak_rss_mb": peak <= TARGETS["peak_rss_mb"],
        "repeat": args.repeat >= MIN_REPEAT,
    }
    summary["met"] = met
    print(json.dumps(summary, indent=2, sort_keys=True))
    return 0 if all(met.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
