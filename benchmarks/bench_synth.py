"""Benchmark: generating the synthetic intersection_a sample vs a bare SUMO run of the same demand.

Sides (each call in its own spawned process: libsumo holds one simulation per process):

* ``synthesize``: ``citysim_twin.synth.synthesize`` of ``--minutes`` of video (SUMO run,
  recording, resampling, noise, CitySim-format writing);
* ``bare_sumo``: a bare libsumo run of the same route file (same network, demand, seed) for the
  same simulated time, with no recording at all.

They alternate (:mod:`harness`, ≥ 5 rounds); the ratio ``synthesize/bare_sumo`` is the cost of
recording and writing on top of SUMO itself. ``--target-runs`` also times 10 and 60 minutes once
each against the issue-9 targets (10 min ≤ 120 s, 60 min ≤ 600 s: absolute times, meaningful on
a comparable, lightly loaded machine only). Prints JSON.
Usage: ``python benchmarks/bench_synth.py [--site intersection_a] [--minutes 2] [--target-runs]``.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from harness import Bench, Seconds

from citysim_twin.network import ensure_network
from citysim_twin.scenario import load_scenario
from citysim_twin.sumo import session
from citysim_twin.synth.config import load_synth_config
from citysim_twin.synth.demand import draw_vehicles, find_routes, routes_xml
from citysim_twin.synth.synthesize import synthesize


def _bare_sumo(site: str, minutes: float) -> dict:
    sc = load_scenario(site)
    cfg = load_synth_config(sc).with_options(minutes=minutes)
    built = ensure_network(sc)
    t0, c0 = time.perf_counter(), time.process_time()
    routes = find_routes(built.net_file, built.georef, cfg)
    vehicles = draw_vehicles(routes, cfg, cfg.warmup_s + minutes * 60)
    with tempfile.TemporaryDirectory() as work:
        rou = Path(work) / "r.rou.xml"
        rou.write_text(routes_xml(routes, vehicles, cfg))
        add = [built.tls_file] if built.tls_file else []
        args = session.sumo_args(built.net_file, additional=add, route_files=[rou], seed=cfg.seed,
                                 extra=["--route-steps", "0"])
        with session.simulation(args) as sim:
            end = cfg.warmup_s + minutes * 60
            steps = 0
            while sim.simulation.getTime() < end:
                sim.simulationStep()
                steps += 1
    return {"seconds": time.perf_counter() - t0, "cpu_seconds": time.process_time() - c0,
            "steps": steps, "vehicles": len(vehicles)}


def _synth(site: str, minutes: float) -> dict:
    sc = load_scenario(site)
    ensure_network(sc)  # build (or reuse) outside the timed part
    with tempfile.TemporaryDirectory() as work:
        t0, c0 = time.perf_counter(), time.process_time()
        meta = synthesize(sc, Path(work) / site, minutes=minutes)
        sec, cpu = time.perf_counter() - t0, time.process_time() - c0
        size = sum(p.stat().st_size for p in (Path(work) / site).rglob("*") if p.is_file())
    rows = sum(s["rows"] for s in meta["segments"])
    return {"seconds": sec, "cpu_seconds": cpu, "rows": rows, "rows_per_s": rows / sec, "bytes": size,
            "segments": len(meta["segments"]), "sumo_version": meta["sumo_version"]}


def _in_process(fn, *args) -> dict:
    ctx = mp.get_context("spawn")
    with ctx.Pool(1) as pool:
        return pool.apply(fn, args)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--site", default="intersection_a")
    ap.add_argument("--minutes", type=float, default=2.0, help="video per alternating round")
    ap.add_argument("--repeats", type=int, default=5, help="alternating rounds (≥ 5)")
    ap.add_argument("--target-runs", action="store_true", help="also 10 and 60 minutes once")
    ap.add_argument("--skip-60", action="store_true", help="with --target-runs: 10 minutes only")
    a = ap.parse_args()
    bench = Bench("synth")  # a cost ratio, no target: the issue-9 targets are absolute times
    _in_process(_synth, a.site, 0.1)  # warm: network build, caches, imports
    last: dict = {}

    def side(fn) -> Callable[[], Seconds]:
        def run() -> Seconds:
            last[fn.__name__] = _in_process(fn, a.site, a.minutes)
            return Seconds(last[fn.__name__]["seconds"])
        return run

    result = bench.result(bench.alternate({"bare_sumo": side(_bare_sumo), "synthesize": side(_synth)},
                                          repeats=a.repeats))
    extra: dict = {"site": a.site, "minutes_per_round": a.minutes, "last_round": last}
    ok = True
    if a.target_runs:
        targets = {"10": 120.0, "60": 600.0}
        for minutes in (10,) if a.skip_60 else (10, 60):
            synth = _in_process(_synth, a.site, minutes)
            target = targets[str(minutes)]
            extra[f"{minutes}_min"] = {"synthesize": synth, "target_s": target,
                                       "meets_target": synth["seconds"] <= target}
            ok = ok and synth["seconds"] <= target
    code = bench.print({"synthesize_vs_bare_sumo": result}, extra)
    return code if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
