"""Benchmark: generating the synthetic intersection_a sample (10 min and 60 min of video).

Targets (issue 9): 10 minutes generated in <= 120 s, 60 minutes in <= 600 s on this machine.
Baseline (same script, same machine, same demand and network): a bare libsumo run of the same
route file for the same simulated time with no recording at all. The ratio synth / baseline is
the cost of recording, resampling, noise and writing on top of SUMO itself.

Each measurement runs in its own spawned process (libsumo holds one simulation per process).
Wall-clock seconds are what the targets are about; CPU seconds of the process are printed too,
because the machine is shared (the load average is printed beside them).
Usage: python benchmarks/bench_synth.py [--site intersection_a] [--skip-60]
Prints a JSON summary.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path


def _bare_sumo(site: str, minutes: float) -> dict:
    from citysim_twin.network import ensure_network
    from citysim_twin.scenario import load_scenario
    from citysim_twin.sumo import session
    from citysim_twin.synth.config import load_synth_config
    from citysim_twin.synth.demand import draw_vehicles, find_routes, routes_xml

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
    from citysim_twin.network import ensure_network
    from citysim_twin.scenario import load_scenario
    from citysim_twin.synth.synthesize import synthesize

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
    ap.add_argument("--skip-60", action="store_true", help="only the 10-minute measurement")
    a = ap.parse_args()
    _in_process(_synth, a.site, 0.1)  # warm: network build, caches, imports
    out: dict = {"site": a.site, "targets_s": {"10": 120, "60": 600},
                 "load_average_at_start": os.getloadavg()[0], "cores": os.cpu_count()}
    for minutes in (10,) if a.skip_60 else (10, 60):
        base = _in_process(_bare_sumo, a.site, minutes)
        synth = _in_process(_synth, a.site, minutes)
        target = out["targets_s"][str(minutes)]
        out[f"{minutes}_min"] = {
            "baseline_bare_sumo": base, "synthesize": synth,
            "ratio_synth_over_bare_sumo": synth["seconds"] / base["seconds"],
            "target_s": target, "meets_target": synth["seconds"] <= target,
        }
    print(json.dumps(out, indent=2, sort_keys=True))
    return 0 if all(v["meets_target"] for k, v in out.items() if k.endswith("_min")) else 1


if __name__ == "__main__":
    raise SystemExit(main())
