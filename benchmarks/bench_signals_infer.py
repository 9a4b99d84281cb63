"""Benchmark: signals inferred from trajectories — accuracy against the true log, and speed.

Reads a synthetic recording once (not timed; its true signal log lies beside it), then for each
measurement-noise variant (exact as written; + σ = 0.3 m position noise and 1 % rows dropped;
+ σ = 0.6 m and 3 %) infers the signal states (:func:`citysim_twin.signal_inference.infer_segment`,
median of ``--repeats`` timed runs) and scores them (:func:`citysim_twin.signal_inference.score`).

Targets (issue 17): green-onset error ≤ 2 s for ≥ 90 % of the true greens of movements with
traffic and movement-state agreement ≥ 95 %, judged on the first two variants. Run
``python benchmarks/bench_signals_infer.py [--data DIR] [--repeats N]``; without ``--data`` the
site's 10-minute sample. Prints one JSON object; exit code 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from citysim_twin import pipeline
from citysim_twin.pipeline.georef import RecordingRead
from citysim_twin.pipeline.signals import check_site, site_stop_lines, true_logs
from citysim_twin.scenario import load_scenario
from citysim_twin.signal_inference import infer_segment, score

SITE = "intersection_a"
VARIANTS = {"as_written": (0.0, 0.0), "noise_0.3m_drop_1pct": (0.3, 0.01),
            "noise_0.6m_drop_3pct": (0.6, 0.03)}
JUDGED = ("as_written", "noise_0.3m_drop_1pct")
ONSET_TARGET, AGREEMENT_TARGET = 0.9, 0.95


def variant(recording: RecordingRead, sigma_m: float, drop: float, seed: int) -> RecordingRead:
    """The recording with extra position noise [m] and a share of rows dropped."""
    if sigma_m == 0.0 and drop == 0.0:
        return recording
    rng = np.random.default_rng(seed)
    tracks = recording.tracks.copy()
    tracks["x"] = tracks["x"] + rng.normal(0.0, sigma_m, len(tracks))
    tracks["y"] = tracks["y"] + rng.normal(0.0, sigma_m, len(tracks))
    tracks = tracks[rng.random(len(tracks)) >= drop].reset_index(drop=True)
    return RecordingRead(recording.path, tracks, recording.read)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", help="synthetic recording folder (default: the 10-min sample)")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    scenario = load_scenario(SITE)
    signal_format, lanes_file = check_site(scenario)
    t0 = time.perf_counter()
    recording = pipeline.read_recording(scenario, args.data)
    read_s = time.perf_counter() - t0
    truth = true_logs(recording, scenario)
    if not truth or truth[0] is None:
        print(f"{recording.label}: no true signal log beside the trajectories", file=sys.stderr)
        return 2
    results: dict[str, dict] = {}
    ok = True
    for name, (sigma, drop) in VARIANTS.items():
        rec = variant(recording, sigma, drop, seed=17)
        times, inferred = [], None
        for _ in range(max(1, args.repeats)):
            t1 = time.perf_counter()
            lines = site_stop_lines(scenario, rec, Path(lanes_file))
            first = rec.tracks[rec.tracks["segment"] == rec.tracks["segment"].min()]
            inferred = infer_segment(first, lines, rec.georef, signal_format.movements,
                                     scenario.fps)
            times.append(time.perf_counter() - t1)
        assert inferred is not None
        s = score(inferred.log, truth[0], inferred.movements_with_traffic(), inferred.frame_span)
        results[name] = {"seconds_median": statistics.median(times),
                         "onset_within_2s_fraction": s.onset_within_2s_fraction,
                         "state_agreement": s.state_agreement,
                         "true_green_onsets": len(s.onset_errors_s),
                         "cycle_s": inferred.cycle_s, "rows": len(rec.tracks)}
        if name in JUDGED:
            ok &= (s.onset_within_2s_fraction or 0.0) >= ONSET_TARGET
            ok &= s.state_agreement >= AGREEMENT_TARGET
    print(json.dumps({"recording": recording.label, "read_s": read_s, "variants": results,
                      "targets": {"onset_within_2s_fraction": ONSET_TARGET,
                                  "state_agreement": AGREEMENT_TARGET, "judged": list(JUDGED)},
                      "targets_met": ok}, indent=2))
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
