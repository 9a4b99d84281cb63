"""Conflict measures: the numpy box-TTC kernel against what users write instead, and a full analysis.

1. **numpy vs pandas per-row** (the common alternative): a rotated-box TTC function written here
   the way users script it by hand — corners with ``math``, separating axes in a Python loop,
   applied with ``DataFrame.apply(axis=1)`` — on ``--pairs`` (≥ 100,000) random pairs, half of
   them close; both sides timed alternately (:mod:`harness`, ≥ 5 rounds) and their TTCs compared
   (overlap flags, contact / no contact, largest difference of finite TTCs in metres).
2. **numpy vs shapely per pair**: the exact geometric reference (Minkowski difference as the
   convex hull of the 16 corner differences, intersected with the relative-motion ray) on
   ``--shapely-pairs`` pairs, alternating, values compared.
3. The kernel alone on 2 M pairs, pre-gathered and with the gather from per-row arrays (as the
   scan does); an absolute rate, machine-dependent.
4. Full analysis (scan + PET + events + report + plots) of a 60-minute intersection_a
   recording (not a comparison; target ≤ 60 s). ``--recording DIR`` uses a recording made with
   ``citysim-twin synthesize intersection_a --minutes 60 --out DIR`` (SUMO, SYNTHETIC); without
   it a numpy stand-in (:func:`citysim_twin.safety.scenes.crossing_traffic`, SYNTHETIC) is used,
   and the summary says so.

Targets (median of per-round ratios): numpy ≥ 20× the pandas per-row function and ≥ 20× shapely.
Prints JSON. Run: ``python benchmarks/bench_conflicts.py [--recording DIR] [--skip-full]``.
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd
import shapely
from harness import Bench

from citysim_twin.io.citysim import read_tracks
from citysim_twin.safety.analysis import analyse_conflicts, write_conflict_outputs
from citysim_twin.safety.measures import Boxes, box_ttc
from citysim_twin.safety.scenes import crossing_traffic
from citysim_twin.scenario import load_scenario
from citysim_twin.tracks import corners_from_pose

HORIZON = 5.0
TARGETS = {"pandas_rowwise/numpy": 20.0, "shapely/numpy": 20.0}


def random_rows(rng, n):
    return (rng.uniform(-40, 40, n), rng.uniform(-40, 40, n), rng.uniform(-np.pi, np.pi, n),
            rng.uniform(0, 20, n), rng.uniform(3.5, 12, n), rng.uniform(1.6, 2.6, n))


def pair_boxes(rng, n_pairs: int) -> tuple[Boxes, Boxes]:
    """``n_pairs`` random box pairs, half of them put near each other (on a collision course
    often enough that contact, no contact and overlap all occur)."""
    a = Boxes.from_pose(*random_rows(rng, n_pairs))
    b = Boxes.from_pose(*random_rows(rng, n_pairs))
    half = n_pairs // 2
    b.x[:half] = a.x[:half] + rng.uniform(-15, 15, half)
    b.y[:half] = a.y[:half] + rng.uniform(-15, 15, half)
    return a, b


# ---- the common alternative: a per-row pandas function, as users script it by hand ------------
def pairs_frame(a: Boxes, b: Boxes) -> pd.DataFrame:
    """One row per pair: both boxes' centre, heading, length, width and velocity."""
    cols: dict[str, np.ndarray] = {}
    for tag, box in (("a", a), ("b", b)):
        cols |= {f"x_{tag}": box.x, f"y_{tag}": box.y, f"heading_{tag}": box.heading,
                 f"length_{tag}": 2 * box.half_length, f"width_{tag}": 2 * box.half_width,
                 f"vx_{tag}": box.vx, f"vy_{tag}": box.vy}
    return pd.DataFrame(cols)


def _corners(x, y, heading, length, width):
    c, s = math.cos(heading), math.sin(heading)
    hl, hw = length / 2, width / 2
    return [(x + c * dl - s * dw, y + s * dl + c * dw)
            for dl, dw in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw))]


def row_ttc(row, horizon: float = HORIZON) -> float:
    """Rotated-box TTC [s] of one pair (separating axes, constant velocities): NaN when the
    boxes overlap now, inf when they do not touch within ``horizon``."""
    ca = _corners(row["x_a"], row["y_a"], row["heading_a"], row["length_a"], row["width_a"])
    cb = _corners(row["x_b"], row["y_b"], row["heading_b"], row["length_b"], row["width_b"])
    wx, wy = row["vx_b"] - row["vx_a"], row["vy_b"] - row["vy_a"]  # B relative to A
    t_enter, t_exit = -math.inf, math.inf
    for heading in (row["heading_a"], row["heading_b"]):
        for ux, uy in ((math.cos(heading), math.sin(heading)),
                       (-math.sin(heading), math.cos(heading))):
            pa = [px * ux + py * uy for px, py in ca]
            pb = [px * ux + py * uy for px, py in cb]
            rate = wx * ux + wy * uy
            lo, hi = min(pa) - max(pb), max(pa) - min(pb)  # B's offset must lie in [lo, hi]
            if rate == 0.0:
                if lo > 0.0 or hi < 0.0:
                    return math.inf  # separated on this axis forever
                continue
            t1, t2 = lo / rate, hi / rate
            t_enter, t_exit = max(t_enter, min(t1, t2)), min(t_exit, max(t1, t2))
    if t_enter > t_exit or t_exit < 0.0:
        return math.inf
    if t_enter < 0.0:
        return math.nan
    return t_enter if t_enter <= horizon else math.inf


def pandas_ttc(frame: pd.DataFrame) -> np.ndarray:
    """The per-row baseline over a whole frame (``DataFrame.apply``, axis=1)."""
    return frame.apply(row_ttc, axis=1).to_numpy(float)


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


def shapely_ttc(a: Boxes, b: Boxes) -> np.ndarray:
    """The shapely reference over all pairs (a Python loop, one geometry per pair)."""
    ca = corners_from_pose(a.x, a.y, a.heading, 2 * a.half_length, 2 * a.half_width)
    cb = corners_from_pose(b.x, b.y, b.heading, 2 * b.half_length, 2 * b.half_width)
    w = np.c_[b.vx - a.vx, b.vy - a.vy]
    return np.array([shapely_ttc_one(ca[k], cb[k], w[k], HORIZON) for k in range(len(a.x))])


def agreement(a: Boxes, b: Boxes, ours: np.ndarray, overlap: np.ndarray, ref: np.ndarray) -> dict:
    """How far a baseline's TTCs are from ours: overlap flags, contact/no-contact, and the
    largest difference of finite TTCs expressed as a distance (× relative speed) [m]."""
    both = np.isfinite(ours) & np.isfinite(ref)
    speed = np.hypot(b.vx - a.vx, b.vy - a.vy)
    return {
        "pairs": int(len(ours)),
        "finite_ttc_pairs": int(both.sum()),
        "overlap_pairs": int(overlap.sum()),
        "overlap_flag_agreement": float(np.mean(overlap == np.isnan(ref))),
        "contact_agreement": float(np.mean(np.isfinite(ours) == np.isfinite(ref))),
        "max_disagreement_m": float(np.max(np.abs(ours[both] - ref[both]) * speed[both]))
        if both.any() else 0.0,
    }


def compare_kernels(bench: Bench, rng, n_pairs: int, n_shapely: int, repeats: int) -> dict:
    """numpy vs pandas per-row on ``n_pairs``; numpy vs shapely on ``n_shapely`` (alternating)."""
    a, b = pair_boxes(rng, n_pairs)
    frame = pairs_frame(a, b)
    box_ttc(a, b, HORIZON)  # warm-up
    numpy_vs_pandas = bench.result(bench.alternate(
        {"numpy": lambda: box_ttc(a, b, HORIZON), "pandas_rowwise": lambda: pandas_ttc(frame)},
        repeats=repeats))
    sa, sb = pair_boxes(rng, n_shapely)
    numpy_vs_shapely = bench.result(bench.alternate(
        {"numpy": lambda: box_ttc(sa, sb, HORIZON), "shapely": lambda: shapely_ttc(sa, sb)},
        repeats=repeats))
    ours, overlap = box_ttc(a, b, HORIZON)
    s_ours, s_overlap = box_ttc(sa, sb, HORIZON)
    # throughput of the kernel alone on many pairs (pre-gathered, and with the gather)
    rows = Boxes.from_pose(*random_rows(rng, 20_000))
    i, j = rng.integers(0, 20_000, 2_000_000), rng.integers(0, 20_000, 2_000_000)
    ga, gb = rows.take(i), rows.take(j)
    kernel = bench.result(bench.alternate(
        {"pre_gathered": lambda: box_ttc(ga, gb, HORIZON),
         "with_gather": lambda: box_ttc(rows.take(i), rows.take(j), HORIZON)}, repeats=repeats))
    return {
        "numpy_vs_pandas_rowwise": numpy_vs_pandas | {
            "pairs": n_pairs, "agreement": agreement(a, b, ours, overlap, pandas_ttc(frame))},
        "numpy_vs_shapely": numpy_vs_shapely | {
            "pairs": n_shapely, "agreement": agreement(sa, sb, s_ours, s_overlap, shapely_ttc(sa, sb))},
        "numpy_kernel_2M_pairs": kernel | {
            "pairs": 2_000_000,
            "pairs_per_s_median": 2_000_000 / kernel["sides"]["pre_gathered"]["median_s"],
            "note": "absolute rate: machine-dependent, only the ratios travel"},
    }


def bench_full(recording: str | None) -> dict:
    scenario = load_scenario("intersection_a")
    t0 = time.perf_counter()
    if recording:
        tracks, _ = read_tracks(recording, scenario, use_cache=False)
        kind = f"SUMO synthetic recording {recording}"
    else:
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
    ap.add_argument("--pairs", type=int, default=100_000, help="pairs for numpy vs pandas")
    ap.add_argument("--shapely-pairs", type=int, default=5_000, help="pairs for numpy vs shapely")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds (≥ 5)")
    ap.add_argument("--skip-full", action="store_true")
    args = ap.parse_args()
    bench = Bench("conflicts", target=TARGETS)
    rng = np.random.default_rng(2024)
    results = compare_kernels(bench, rng, args.pairs, args.shapely_pairs, args.repeats)
    extra: dict[str, object] = {"horizon_s": HORIZON}
    if not args.skip_full:
        extra["full_analysis_60min"] = bench_full(args.recording)
    return bench.print(results, extra)


if __name__ == "__main__":
    raise SystemExit(main())
