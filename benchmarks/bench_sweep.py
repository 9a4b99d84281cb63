"""Sweep: N model-driven 10-minute intersection_a runs (replay + conflict analysis each) on a
2-worker Dask LocalCluster, against the same runs serially in one process and on a plain
``ProcessPoolExecutor`` (spawn) of the same size.

Targets (median of per-round ratios, :mod:`harness`): ``serial/dask`` ≥ 1.8 (2 workers), and
``pool/dask`` ≥ 1/1.1 (the Dask path at most 10 % slower than a plain process pool). Every side
includes starting its workers (what a user waits for). Also reported: runs/s, the Dask path's
peak memory per worker (``VmHWM`` of each worker process), each side's median run time, whether
the three sides' tables are identical, and a CPU check (a pure-Python loop alone and in
``workers`` processes at once, before and after: does the shared machine give two cores now?).

Data: the site's standard 10-minute SYNTHETIC sample (generated into the user's cache on first
use, about a minute). The runs differ by seed only (recorded signals, observed demand).
Run standalone: ``python benchmarks/bench_sweep.py [--runs 200] [--workers 2]
[--duration-s 600] [--repeats 1]``. Prints JSON; exit code 1 when a target is missed.
"""

from __future__ import annotations

import argparse
import multiprocessing
import statistics
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from functools import partial
from pathlib import Path

import pandas as pd
from harness import Bench, Seconds

TARGETS = {"serial/dask": 1.8, "pool/dask": 1.0 / 1.1}


def burn(_: int = 0) -> float:
    """Seconds of a fixed pure-Python loop (the CPU check: alone vs two at once)."""
    t = time.perf_counter()
    x = 0
    for i in range(20_000_000):
        x += i
    return time.perf_counter() - t


def cpu_check(workers: int) -> dict:
    """Whether this machine runs ``workers`` CPU-bound processes at once at full speed now."""
    alone = burn()
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        together = pool.map(burn, range(workers))
    return {"alone_s": alone, "concurrent_s": together,
            "slowdown_concurrent": max(together) / alone}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=200, help="runs per side (default 200)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration-s", type=float, default=600.0, help="length of each run [s]")
    ap.add_argument("--repeats", type=int, default=1, help="alternating rounds")
    args = ap.parse_args(argv)

    from citysim_twin.pipeline.common import load_site
    from citysim_twin.pipeline.georef import network_for, read_recording
    from citysim_twin.sweep.run import prepare_runs, run_one
    from citysim_twin.sweep.runner import (
        Executor,
        execute,
        order_columns,
        peak_rss_mb,
        run_tasks,
    )
    from citysim_twin.sweep.spec import load_spec

    tmp = Path(tempfile.mkdtemp(prefix="bench-sweep-"))
    spec_file = tmp / "bench.toml"
    spec_file.write_text(f"[sweep]\nname = 'bench'\nduration_s = {args.duration_s}\n"
                         f"seeds = {list(range(1, args.runs + 1))}\n", encoding="utf-8")
    scenario = load_site("intersection_a")
    recording = read_recording(scenario, None)
    built = network_for(scenario, recording, None).built
    tracks = recording.tracks
    t0 = tracks.groupby("segment")["t"].transform("min")
    tracks = tracks[tracks["t"] - t0 <= args.duration_s].reset_index(drop=True)
    spec = load_spec(spec_file, movements=tuple(scenario.signal_format.movements))
    tasks, _ = prepare_runs(spec, scenario, built.net_file, built.georef, built.tls_file,
                            recording.path, tracks, tmp / "work", tmp)
    tables: dict[str, pd.DataFrame] = {}
    memory: dict[str, dict] = {}
    rounds = {"dask": 0}

    def as_table(results: list[dict]) -> pd.DataFrame:
        rows = [r["row"] | {"attempts": 1} for r in results]
        return order_columns(pd.DataFrame(rows), rows[0]).sort_values("run_id").reset_index(drop=True)

    run_walls: dict[str, list[float]] = {"dask": [], "pool": [], "serial": []}

    def dask_side() -> Seconds:
        rounds["dask"] += 1
        out = run_tasks(tasks, tmp / f"dask{rounds['dask']}.parquet",
                        Executor("dask", args.workers))
        tables["dask"] = out.table
        by_worker: dict[str, float] = {}
        for m in out.runs:
            by_worker[m["worker"]] = max(by_worker.get(m["worker"], 0.0), m["peak_rss_mb"])
        memory["dask"] = by_worker
        run_walls["dask"] += [m["wall_s"] for m in out.runs]
        return Seconds(out.wall_s)

    def pool_side() -> Seconds:
        t = time.perf_counter()
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
            results = list(pool.map(partial(execute, run_one), tasks))
        wall = time.perf_counter() - t
        tables["pool"] = as_table(results)
        run_walls["pool"] += [r["wall_s"] for r in results]
        return Seconds(wall)

    def serial_side() -> Seconds:
        t = time.perf_counter()
        results = [execute(run_one, task) for task in tasks]
        wall = time.perf_counter() - t
        tables["serial"] = as_table(results)
        memory["serial"] = {"this process": peak_rss_mb()}
        run_walls["serial"] += [r["wall_s"] for r in results]
        return Seconds(wall)

    cpu_before = cpu_check(args.workers)
    bench = Bench("sweep", target=TARGETS)
    times = bench.alternate({"dask": dask_side, "serial": serial_side, "pool": pool_side},
                            repeats=args.repeats)
    result = bench.result(times)
    dask_best = min(times["dask"])
    identical = {k: bool(tables[k].equals(tables["dask"])) for k in ("serial", "pool")}
    extra = {"runs": args.runs, "workers": args.workers, "run_duration_s": args.duration_s,
             "runs_per_s_dask_best": args.runs / dask_best,
             "runs_per_s_serial_best": args.runs / min(times["serial"]),
             "peak_rss_mb": memory, "tables_identical_to_dask": identical,
             "run_wall_s_median": {k: statistics.median(v) for k, v in run_walls.items() if v},
             "vehicles_per_run": int(tables["dask"]["vehicles_demand"].iloc[0]),
             "cpu_check": {"before": cpu_before, "after": cpu_check(args.workers)}}
    return bench.print({"sweep": result}, extra)


if __name__ == "__main__":
    sys.exit(main())
