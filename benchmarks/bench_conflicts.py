"""Benchmark of the conflict measures and of a full conflict analysis.

1. Box TTC throughput of the numpy separating-axis kernel (pairs/s), on pre-gathered pairs and
   including the gather from per-row arrays (as the scan does); target ≥ 5 M pairs/s.
2. Baseline in this script: a per-pair shapely reference (Minkowski difference as the convex hull
   of the 16 corner differences, intersected with the relative-motion ray); target: numpy ≥ 20×.
   Both are run on the same pairs, and their TTCs are compared (max disagreement in metres).
3. Full analysis (scan + PET + events + report + plots) of a 60-minute intersection_a
   recording; target ≤ 60 s. ``--recording DIR`` uses a recording made with
   ``citysim-twin synthesize intersection_a --minutes 60 --out DIR`` (SUMO, SYNTHETIC); without
   it a numpy stand-in (:func:`citysim_twin.safety.scenes.crossing_traffic`, SYNTHETIC) is used,
   and the summary says so.

Prints a JSON summary. Run: ``python benchmarks/bench_conflicts.py [--recording DIR]``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np
import shapely

from citysim_twin.safety.measures import Boxes, box_ttc
from citysim_twin.tracks import corners_from_pose

HORIZON = 5.0


def random_rows(rng, n):
    return (rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), rng.uniform(-np.pi, np.pi, n),
            rng.uniform(0, 20, n), rng.uniform(3.5, 12, n), rng.uniform(1.6, 2.6, n))


def bench_numpy(n_pairs: int, repeats: int, rng) -> dict:
    rows = Boxes.from_pose(*random_rows(rng, 20_000))
    i = rng.integers(0, 20_000, n_pairs)
    j = rng.integers(0, 20_000, n_pairs)
    a, b = rows.take(i), rows.take(j)
    box_ttc(a, b, HORIZON)  # warm-up
    best = best_gather = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        box_ttc(a, b, HORIZON)
        best = min(best, time.perf_counter() - t0)
        t0 = time.perf_counter()
        box_ttc(rows.take(i), rows.take(j), HORIZON)
        best_gather = min(best_gather, time.perf_counter() - t0)
    return {"pairs": n_pairs, "seconds": best, "pairs_per_s": n_pairs / best,
            "pairs_per_s_with_gather": n_pairs / best_gather}


def shapely_ttc_one(ca: np.ndarray, cb: np.ndarray, w: np.ndarray, horizon: float) -> float:
    """Per-pair reference TTC [s] with shapely: NaN = overlapping now, inf = no contact."""
    diff = (cb[:, None, :] - ca[None, :, :]).reshape(16, 2)
    hull = shapely.MultiPoint(diff).convex_hull
    origin = shapely.Point(0.0, 0.0)
    if hull.intersects(origin):
        return float("nan")
    end = (-w[0] * horizon, -w[1] * horizon)
    if end == (0.0, 0.0):
        return float("inf")
    inside = shapely.LineString([(0.0, 0.0), end]).intersection(hull)
    if inside.is_empty:
        return float("inf")
    return origin.distance(inside) / float(np.hypot(w[0], w[1]))


def bench_shapely(n_pairs: int, rng) -> tuple[dict, dict]:
    a = Boxes.from_pose(*random_rows(rng, n_pairs))
    b = Boxes.from_pose(*random_rows(rng, n_pairs))
    # put half the pairs on a collision course so both code paths are exercised
    b.x[: n_pairs // 2] = a.x[: n_pairs // 2] + rng.uniform(-15, 15, n_pairs // 2)
    b.y[: n_pairs // 2] = a.y[: n_pairs // 2] + rng.uniform(-15, 15, n_pairs // 2)
    ca = corners_from_pose(a.x, a.y, a.heading, 2 * a.half_length, 2 * a.half_width)
    cb = corners_from_pose(b.x, b.y, b.heading, 2 * b.half_length, 2 * b.half_width)
    w = np.c_[b.vx - a.vx, b.vy - a.vy]
    t0 = time.perf_counter()
    ref = np.array([shapely_ttc_one(ca[k], cb[k], w[k], HORIZON) for k in range(n_pairs)])
    seconds = time.perf_counter() - t0
    ours, overlap = box_ttc(a, b, HORIZON)
    both = np.isfinite(ours) & np.isfinite(ref)
    speed = np.hypot(w[:, 0], w[:, 1])
    agreement = {
        "pairs": n_pairs,
        "finite_ttc_pairs": int(both.sum()),
        "overlap_flag_agreement": float(np.mean(overlap == np.isnan(ref))),
        "max_disagreement_m": float(np.max(np.abs(ours[both] - ref[both]) * speed[both]))
        if both.any() else 0.0,
    }
    return {"pairs": n_pairs, "seconds": seconds, "pairs_per_s": n_pairs / seconds}, agreement


def bench_full(recording: str | None) -> dict:
    from citysim_twin.safety.analysis import analyse_conflicts, write_conflict_outputs
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario("intersection_a")
    t0 = time.perf_counter()
    if recording:
        from citysim_twin.io.citysim import read_tracks

        tracks, _ = read_tracks(recording, scenario, use_cache=False)
        kind = f"SUMO synthetic recording {recording}"
    else:
        from citysim_twin.safety.scenes import crossing_traffic

        tracks = crossing_traffic(60.0, seed=1, vehicles_per_min=50)
        kind = "numpy stand-in (scenes.crossing_traffic, SYNTHETIC): no 60-min recording given"
    read_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    analysis = analyse_conflicts(tracks, scenario)
    analyse_s = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        write_conflict_outputs(analysis, Path(tmp))
        write_s = time.perf_counter() - t1
    total = analyse_s + write_s
    return {
        "input": kind,
        "rows": int(len(tracks)),
        "vehicles": int(tracks["track_id"].nunique()),
        "duration_s": float(analysis.report["tracks"]["duration_s"]),
        "read_s": read_s,
        "analyse_s": analyse_s,
        "stages_s": analysis.timings_s,
        "write_outputs_s": write_s,
        "analysis_total_s": total,
        "events": analysis.report["events"],
        "pet_lt_1_box_vs_centre": [analysis.report["counts"]["pet"]["box"]["1"],
                                   analysis.report["counts"]["pet"]["centre"]["1"]],
        "work": analysis.report["work"],
        "target_s": 60.0,
        "meets_target": total <= 60.0,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recording", help="60-minute intersection_a recording folder")
    ap.add_argument("--pairs", type=int, default=2_000_000)
    ap.add_argument("--shapely-pairs", type=int, default=3000)
    ap.add_argument("--skip-full", action="store_true")
    args = ap.parse_args()
    rng = np.random.default_rng(2024)
    numpy_res = bench_numpy(args.pairs, 5, rng)
    shapely_res, agreement = bench_shapely(args.shapely_pairs, rng)
    summary = {
        "machine_load_1min": os.getloadavg()[0],
        "cpus": os.cpu_count(),
        "ttc_numpy": numpy_res,
        "ttc_shapely_per_pair_baseline": shapely_res,
        "ttc_agreement": agreement,
        "speedup_vs_shapely": numpy_res["pairs_per_s"] / shapely_res["pairs_per_s"],
        "targets": {"numpy_pairs_per_s": 5e6, "speedup_vs_shapely": 20.0},
    }
    summary["meets_targets"] = (numpy_res["pairs_per_s"] >= 5e6
                                and summary["speedup_vs_shapely"] >= 20.0)
    if not args.skip_full:
        summary["full_analysis_60min"] = bench_full(args.recording)
    print(json.dumps(summary, indent=2, sort_keys=True, default=float))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
