"""Calibration: evaluations per second of the numpy IDM surrogate vs SUMO-in-the-loop, persistent
libsumo vs a restart per run, and 1,000 leader–follower pairs with 2 workers (target ≤ 10 min).

Data: SYNTHETIC platoons simulated in SUMO with known IDM parameters (0.1 m box noise), 60 s
each (:mod:`citysim_twin.calibration.synthetic`). The compared sides alternate (:mod:`harness`,
≥ 5 rounds) on one pair: ``surrogate`` vs ``sumo_population`` (one 50-candidate DE population,
IDM; Krauss reported beside it) and ``sumo_single_run`` (persistent libsumo) vs
``sumo_restart_per_run`` (a fresh libsumo start per run — the baseline). Targets (median of
per-round ratios): the surrogate ≥ 3× SUMO's population runs, persistent ≥ 2× restarting.
Run standalone: ``python benchmarks/bench_calibration.py [--pairs 1000] [--workers 2]
[--skip-full]``. Prints JSON (a markdown table on stderr); exit code 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from harness import Bench, Seconds

TARGET_S = 600.0
TARGETS = {"sumo_population/surrogate": 3.0, "sumo_restart_per_run/sumo_single_run": 2.0}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=60.0, help="pair length [s]")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds (≥ 5)")
    ap.add_argument("--skip-full", action="store_true", help="only the evaluation rates")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-calibration-"))
    os.environ.setdefault("CITYSIM_TWIN_CACHE", str(tmp / "cache"))

    # imported after CITYSIM_TWIN_CACHE is set: the benchmark's cache is its own temporary one
    from citysim_twin.calibration import pair_sim
    from citysim_twin.calibration.fit import evaluate
    from citysim_twin.calibration.models import get_model
    from citysim_twin.calibration.objective import Objective
    from citysim_twin.calibration.run import CalibrationConfig, calibrate
    from citysim_twin.calibration.synthetic import as_truth, make_platoons
    from citysim_twin.scenario import load_scenario
    from citysim_twin.sumo import session

    followers = 10
    platoons = int(np.ceil(args.pairs / followers))
    t0 = time.perf_counter()
    tracks, truth = make_platoons(platoons, followers, args.duration, seed=7, noise_m=0.1)
    gen_s = time.perf_counter() - t0

    # --- evaluations per second on one 60 s pair, one DE population (50 candidates) ---
    from citysim_twin.calibration.pairs import extract_pairs

    pairs, _ = extract_pairs(tracks[tracks["lane_id"] == 0])
    pair = pairs[0]
    idm = get_model("idm")
    rng = np.random.default_rng(0)
    lo, hi = np.array(idm.bounds).T
    X = lo + rng.random((50, len(lo))) * (hi - lo)
    obj = Objective()
    krauss = get_model("krauss")

    def restart_per_run() -> Seconds:  # baseline: a fresh libsumo start for the single run
        t0 = time.perf_counter()  # a user's loop pays close + start + run per run
        pair_sim._process_sim.clear()
        session.close()
        evaluate(pair, idm, X[:1], obj, "sumo")
        seconds = time.perf_counter() - t0
        evaluate(pair, idm, X[:1], obj, "sumo")  # untimed: the next side finds SUMO running
        return Seconds(seconds)

    bench = Bench("calibration", target=TARGETS)
    per_eval = {"surrogate": len(X), "sumo_population": len(X), "sumo_population_krauss": len(X)}
    population = bench.result(bench.alternate({
        "surrogate": lambda: evaluate(pair, idm, X, obj, "surrogate"),
        "sumo_population": lambda: evaluate(pair, idm, X, obj, "sumo"),
        "sumo_population_krauss": lambda: evaluate(pair, krauss, X, obj, "sumo"),
    }, repeats=args.repeats, warmup=1))
    single = bench.result(bench.alternate({
        "sumo_single_run": lambda: evaluate(pair, idm, X[:1], obj, "sumo"),
        "sumo_restart_per_run": restart_per_run,
    }, repeats=args.repeats, warmup=1))
    evals_per_s = {name: per_eval[name] / side["median_s"]
                   for name, side in population["sides"].items()}
    evals_per_s |= {name: 1.0 / side["median_s"] for name, side in single["sides"].items()}
    results = {"population_50": population, "single_run": single}
    if args.skip_full:
        code = bench.print(results, {"evaluations_per_s_median": evals_per_s})
        _table(evals_per_s, results, None, args.workers)
        return code

    # --- 1,000 pairs calibrated end to end with N workers ---
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    report = calibrate(load_scenario("intersection_a"), CalibrationConfig(max_pairs=args.pairs),
                       out_dir=tmp / "out", tracks=tracks, truth=as_truth(truth),
                       workers=args.workers)
    wall = time.perf_counter() - t0
    gt = report["ground_truth"]["classes"]
    full = {
        "pairs": report["pairs_fitted"],
        "pair_duration_s": args.duration,
        "workers": args.workers,
        "calibration_wall_s": wall,
        "target_s": TARGET_S,
        "target_met": wall <= TARGET_S,
        "fit_seconds": report["fit_seconds"],
        "evaluations": report["evaluations"],
        "evaluations_per_s_calibration": report["evaluations_per_s"],
        "ground_truth_rel_error_vs_followers": {
            c: {k: v["rel_error_vs_followers"] for k, v in d["params"].items()}
            for c, d in gt.items()
        },
        "data_generation_s": gen_s,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
    }
    code = bench.print(results, {"evaluations_per_s_median": evals_per_s, "full_calibration": full})
    _table(evals_per_s, results, full, args.workers)
    return code if full["target_met"] else 1


def _table(evals_per_s: dict, results: dict, full: dict | None, workers: int) -> None:
    """The figures as a markdown table, on stderr (stdout carries the JSON only)."""
    lines = ["", "| measure | value |", "|---|---|"]
    if full is not None:
        lines.append(f"| {full['pairs']} pairs, {workers} workers | {full['calibration_wall_s']:.1f} s "
                     f"(target ≤ {TARGET_S:.0f} s) |")
    lines += [f"| evaluations/s (median), {k} | {v:,.0f} |" for k, v in evals_per_s.items()]
    for r in results.values():
        lines += [f"| ratio {k} (median of pairs) | {v['median_of_pairs']:.1f}× |"
                  for k, v in r["ratios"].items()]
    print("\n".join(lines), file=sys.stderr)

if __name__ == "__main__":
    sys.exit(main())
