"""Networks from tracks: ``build SITE --from-tracks`` then replay, against the OSM-based network.

For each site (default intersection_a and expressway_a) on its standard 10-minute SYNTHETIC
sample (``--data DIR`` to pin a recording; otherwise resolved as every command does, generated
into the cache on first use):

* speed — ``from_tracks``: ``pipeline.build(from_tracks=True)`` (lanes and movements of the
  recording, no OSM) vs ``osm``: the site's usual build (OSM reconstruction + lane refinement),
  alternating (:mod:`harness`); ratio ``osm/from_tracks``; target: the build ≤ 30 s;
* fidelity — ``replay --mode exact`` on the from-tracks network: box-centre p99 ≤ 0.05 m, lane
  agreement ≥ 99.5 %, 0 vehicles lost (the exact-replay targets of
  :data:`citysim_twin.replay.run.EXACT_TARGETS`), and vehicles the map matching could not
  route (the same on the OSM network, for comparison); ``replay --mode model`` on both
  networks: travel-time MAE of the from-tracks network ≤ 1.2 × the OSM network's.

``--lanes inferred`` builds the from-tracks network on lanes inferred from the recording
alone (a copy of the scenario without its lane file,
:func:`citysim_twin.testing.inferred_site.without_lane_file`; the OSM network stays the site's
own), as for a site of which only trajectories are known. ``--noise SIGMA`` measures on a
SYNTHETIC copy of the recording with that position noise [m] and 1 % of rows dropped
(:func:`citysim_twin.testing.inferred_site.noisy_recording`, noise drawn with ``--seed``,
default 17), every network replaying that copy.

Prints JSON; exits 1 when a target is missed.
Usage: ``python benchmarks/bench_from_tracks.py [--repeats 5] [--site SITE ...] [--data DIR]
[--lanes file|inferred] [--noise SIGMA] [--seed N]``.
"""

from __future__ import annotations

import argparse
import logging
import tempfile
from pathlib import Path

from harness import Bench

from citysim_twin import pipeline
from citysim_twin.pipeline.recordings import resolve_recording
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.inferred_site import noisy_recording, without_lane_file

BUILD_TARGET_S = 30.0
MAE_RATIO_TARGET = 1.2
EXACT_KEYS = ("position_error_p99_m", "lane_agreement", "lane_agreement_junctions",
              "vehicles_lost", "vehicles_unmatched", "vehicles_observed", "vehicles_replayed",
              "teleports")
BUILD_KEYS = ("edges", "junctions", "tls", "lanes_source", "lanes_matched_fraction",
              "lane_offset_mean_m", "width_error_mean_m", "signal_mismatch_steps", "seconds")


def measure(site: str, data: Path, work: Path, repeats: int, bench: Bench, *,
            inferred: bool = False) -> tuple[dict, bool]:
    """Timings, build report figures and replay fidelity of one site (``inferred``: the
    from-tracks network on lanes inferred from ``data``); (result, targets met)."""
    ft_out, osm_out = work / "ft", work / "osm"
    ft_site = str(without_lane_file(site, work)) if inferred else site
    ft_name = f"{site}_inferred" if inferred else site

    def from_tracks() -> None:
        pipeline.build(pipeline.BuildJob(site=ft_site, out=ft_out, data=data, from_tracks=True))

    def osm() -> None:
        pipeline.build(pipeline.BuildJob(site=site, out=osm_out))

    times = bench.alternate({"from_tracks": from_tracks, "osm": osm}, repeats=repeats)
    result = bench.result(times)
    report = pipeline.build(pipeline.BuildJob(site=ft_site, out=ft_out, data=data,
                                              from_tracks=True)).report
    built = {k: report.get(k) for k in BUILD_KEYS} | {
        "movement_connections": {k: v for k, v in report["movement_connections"].items()
                                 if k != "missing"},
        "from_tracks": {k: v for k, v in report["from_tracks"].items()
                        if k in ("carriageways", "legs", "polygons", "movements_observed")}}

    def replay(name: str, network: Path, mode: str) -> dict:
        job = pipeline.ReplayJob(site=name, data=data, network=network, mode=mode,
                                 out=work / f"replay_{mode}_{network.parent.name}")
        return pipeline.replay(job).report

    exact = replay(ft_site, ft_out / ft_name, "exact")
    exact_osm = replay(site, osm_out / site, "exact")
    model_ft = replay(ft_site, ft_out / ft_name, "model")["travel_time_mae_s"]
    model_osm = replay(site, osm_out / site, "model")["travel_time_mae_s"]
    ratio = model_ft / model_osm if model_ft is not None and model_osm else None
    median_build = sorted(times["from_tracks"])[len(times["from_tracks"]) // 2]
    met = (exact["position_error_p99_m"] is not None and exact["position_error_p99_m"] <= 0.05
           and exact["lane_agreement"] >= 0.995 and exact["vehicles_lost"] == 0
           and ratio is not None and ratio <= MAE_RATIO_TARGET
           and median_build <= BUILD_TARGET_S)
    result |= {"build_report": built, "exact": {k: exact.get(k) for k in EXACT_KEYS},
               "exact_osm": {k: exact_osm.get(k) for k in EXACT_KEYS},
               "model_travel_time_mae_s": {"from_tracks": model_ft, "osm": model_osm,
                                           "ratio": ratio, "target_ratio": MAE_RATIO_TARGET},
               "build_median_s": median_build, "build_target_s": BUILD_TARGET_S,
               "targets_met": met, "recording": str(data),
               "lanes": "inferred from tracks" if inferred else "lane file"}
    return result, met


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", "--repeat", type=int, default=5, help="rounds (≥ 5)")
    parser.add_argument("--site", action="append", help="site (repeatable; default both)")
    parser.add_argument("--data", type=Path, help="recording (one site only)")
    parser.add_argument("--lanes", choices=("file", "inferred"), default="file",
                        help="from-tracks network on the site's lane file or on lanes "
                             "inferred from the recording alone")
    parser.add_argument("--noise", type=float, default=0.0,
                        help="position noise [m] added to the recording (1 %% rows dropped)")
    parser.add_argument("--seed", type=int, default=17, help="seed of the noise (--noise)")
    args = parser.parse_args()
    logging.basicConfig(level=logging.WARNING)
    sites = args.site or ["intersection_a", "expressway_a"]
    if args.data is not None and len(sites) != 1:
        parser.error("--data needs exactly one --site")
    bench = Bench("from_tracks")
    results, ok = {}, True
    with tempfile.TemporaryDirectory() as tmp:
        for site in sites:
            data = Path(args.data or resolve_recording(load_scenario(site)))
            if args.noise > 0:
                data = noisy_recording(site, data, Path(tmp) / f"{site}_noisy", args.noise,
                                       seed=args.seed)
            results[site], met = measure(site, Path(data), Path(tmp) / site, args.repeats, bench,
                                         inferred=args.lanes == "inferred")
            results[site] |= {"noise_m": args.noise, "rows_dropped": 0.01 if args.noise else 0,
                              "noise_seed": args.seed if args.noise else None}
            ok &= met
    code = bench.print(results, extra={"targets_met": ok})
    return code or (0 if ok else 1)


if __name__ == "__main__":
    raise SystemExit(main())
