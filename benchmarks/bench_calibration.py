"""Calibration throughput: 1,000 leader–follower pairs with 2 workers (target ≤ 10 min), and
evaluations per second of the numpy IDM surrogate vs SUMO-in-the-loop (persistent libsumo),
with a restart-per-run libsumo baseline.

Data: SYNTHETIC platoons simulated in SUMO with known IDM parameters (0.1 m box noise), 60 s
each (:mod:`citysim_twin.calibration.synthetic`). Run standalone:
``python benchmarks/bench_calibration.py [--pairs 1000] [--workers 2]``. Prints JSON and a
markdown table; exit code 1 when the 10-minute target is missed.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_S = 600.0


def _evals_per_s(fn, n_evals: int, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n_evals / best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=60.0, help="pair length [s]")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="bench-calibration-"))
    os.environ.setdefault("CITYSIM_TWIN_CACHE", str(tmp / "cache"))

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
    surrogate = _evals_per_s(lambda: evaluate(pair, idm, X, obj, "surrogate"), len(X))
    sumo_pop = _evals_per_s(lambda: evaluate(pair, idm, X, obj, "sumo"), len(X))
    sumo_one = _evals_per_s(lambda: evaluate(pair, idm, X[:1], obj, "sumo"), 1, repeat=5)
    krauss = get_model("krauss")
    sumo_krauss = _evals_per_s(lambda: evaluate(pair, krauss, X, obj, "sumo"), len(X))

    def restart_per_run():  # baseline: a fresh libsumo start for every single run
        for _ in range(5):
            pair_sim._process_sim.clear()
            session.close()
            evaluate(pair, idm, X[:1], obj, "sumo")
    restart = _evals_per_s(restart_per_run, 5, repeat=1)

    # --- 1,000 pairs calibrated end to end with N workers ---
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    report = calibrate(load_scenario("intersection_a"), CalibrationConfig(max_pairs=args.pairs),
                       out_dir=tmp / "out", tracks=tracks, truth=as_truth(truth),
                       workers=args.workers)
    wall = time.perf_counter() - t0
    gt = report["ground_truth"]["classes"]
    result = {
        "pairs": report["pairs_fitted"],
        "pair_duration_s": args.duration,
        "workers": args.workers,
        "calibration_wall_s": wall,
        "target_s": TARGET_S,
        "target_met": wall <= TARGET_S,
        "fit_seconds": report["fit_seconds"],
        "evaluations": report["evaluations"],
        "evaluations_per_s_calibration": report["evaluations_per_s"],
        "evaluations_per_s": {
            "surrogate_population_50": surrogate,
            "sumo_in_the_loop_population_50_idm": sumo_pop,
            "sumo_in_the_loop_population_50_krauss": sumo_krauss,
            "sumo_in_the_loop_single_run": sumo_one,
            "baseline_sumo_restart_per_run": restart,
        },
        "ratios": {
            "surrogate_vs_sumo_population": surrogate / sumo_pop,
            "persistent_vs_restart_single_run": sumo_one / restart,
        },
        "ground_truth_rel_error_vs_followers": {
            c: {k: v["rel_error_vs_followers"] for k, v in d["params"].items()}
            for c, d in gt.items()
        },
        "data_generation_s": gen_s,
        "load_average_before": list(load_before),
        "load_average_after": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
    }
    print(json.dumps(result, indent=2, sort_keys=True))
    e = result["evaluations_per_s"]
    print("\n| measure | value |\n|---|---|")
    print(f"| {result['pairs']} pairs, {args.workers} workers | {wall:.1f} s "
          f"(target ≤ {TARGET_S:.0f} s) |")
    for k, v in e.items():
        print(f"| evaluations/s, {k} | {v:,.0f} |")
    for k, v in result["ratios"].items():
        print(f"| ratio {k} | {v:.1f}× |")
    return 0 if result["target_met"] else 1


if __name__ == "__main__":
    sys.exit(main())
