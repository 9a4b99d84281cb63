"""Benchmark: each dataset reader (io.datasets) on a highD-sized recording, against pandas.

For every format a SYNTHETIC recording of ``--rows`` rows (default 1.3 M, highD's common size
per recording) is written in the format's layout by ``citysim_twin.testing.dataset_factory``
(a generated truth tiled with new ids and shifted clocks), then, alternately (shared harness,
``--repeat`` rounds, order reversed every other round, one untimed warm-up):

* ``reader`` — ``citysim_twin.io.datasets.read_dataset(path, fmt)``: parse of the used columns,
  units and frames, classes, the (track, frame) order and duplicate check, the canonical table;
* ``pandas`` — ``pandas.read_csv`` of the same track file(s) (INTERACTION and SinD: vehicles
  and pedestrians) with its defaults (all columns, no conversion at all; NGSIM's text files with
  whitespace-separated, no header): what a user's own script starts with.

Reported per format: best and median seconds of each side, the ratio ``pandas/reader`` (> 1:
the reader is faster), and ``rows_per_s`` of the reader (rows / best and / median seconds).
Target (the issue's): reader ≥ 1,000,000 rows/s on the median run of every format
(``absolute_targets``; absolute figures vary with the machine's load). The ratio
``pandas/reader`` (median of the per-round ratios) is reported beside it, not judged: pandas
only parses (all columns, no units, frames, classes or checks). Prints one JSON object; exit 1
when a target is missed. Usage: ``python benchmarks/bench_dataset_read.py [--rows N] [--repeat N]
[--formats highd,ngsim,ngsim_txt,...] [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from harness import Bench

ROWS_PER_S = 1_000_000.0
FORMATS = ("highd", "ind", "interaction", "sind", "ngsim")
"""Benchmarked by default (format names); ``--formats ngsim_txt`` adds NGSIM's original
headerless text files (parsed by pandas' whitespace parser: no multithreaded Arrow parse)."""


def tile(truth, rows: int):
    """``truth`` repeated (new ids, clocks shifted by its duration) until it has ``rows`` rows;
    vehicle ids stay below the pedestrian id base 1_000_000 of INTERACTION and SinD (they ran
    over it before: the readers' tables then needed a sort a real recording does not)."""
    import numpy as np
    import pandas as pd

    n = int(np.ceil(rows / len(truth)))
    span = int(truth["frame"].max()) + 1
    veh = truth["id"] < 1_000_000
    # ids packed per copy, so vehicles stay below the pedestrians' 1_000_000 base
    v_stride = int(truth.loc[veh, "id"].max()) + 1 if veh.any() else 1
    p_stride = int(truth.loc[~veh, "id"].max()) - 1_000_000 + 1 if (~veh).any() else 1
    if n * v_stride >= 1_000_000:
        raise SystemExit(f"--rows {rows}: too many copies for the vehicle id space")
    parts = []
    for k in range(n):
        part = truth.copy()
        part["id"] = np.where(veh, part["id"] + k * v_stride, part["id"] + k * p_stride)
        part["frame"] = part["frame"] + k * span
        parts.append(part)
    out = pd.concat(parts, ignore_index=True).iloc[:rows]
    out["t"] = out["frame"] / 25.0
    return out.sort_values(["id", "frame"], kind="stable").reset_index(drop=True)


def generate(fmt: str, folder: Path, rows: int) -> tuple[Path, list[Path]]:
    """(path to give the reader, the track files pandas reads) of a ``rows``-row recording."""
    from citysim_twin.testing import dataset_factory as fx

    if fmt in ("highd", "ngsim", "ngsim_txt"):
        base = fx.freeway_truth(duration_s=60.0, fps=25.0 if fmt == "highd" else 10.0,
                                directions=(1, -1) if fmt == "highd" else (1,), seed=1)
    else:
        base = fx.intersection_truth(duration_s=120.0, fps=25.0 if fmt == "ind" else 10.0)
    truth = tile(base, rows)
    if fmt == "highd":
        fx.write_highd(folder, truth)
        return folder, [folder / "01_tracks.csv"]
    if fmt == "ind":
        fx.write_levelx_xcenter(folder / "data", truth, with_map=False)
        return folder / "data", [folder / "data" / "00_tracks.csv"]
    if fmt == "interaction":
        fx.write_interaction(folder, truth)
        sub = folder / "recorded_trackfiles" / "DR_USA_Intersection_FX"
        return sub, [sub / "vehicle_tracks_000.csv", sub / "pedestrian_tracks_000.csv"]
    if fmt == "sind":
        fx.write_sind(folder, truth)
        return folder, [folder / "Veh_smoothed_tracks.csv", folder / "Ped_smoothed_tracks.csv"]
    if fmt == "ngsim_txt":
        path = folder / "US-101" / "trajectories-0750am-0805am.txt"
        fx.write_ngsim(path, truth, duplicates=0, layout="txt")
        return path, [path]
    path = folder / "us-101.csv"
    fx.write_ngsim(path, truth, duplicates=0)
    return path, [path]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", type=int, default=1_300_000)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--formats", default=",".join(FORMATS))
    ap.add_argument("--keep", type=Path, help="write the recordings here and keep them")
    args = ap.parse_args()
    import pandas as pd

    from citysim_twin.io.datasets import read_dataset

    formats = [f for f in args.formats.split(",") if f]
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_dataset_read."))
    bench = Bench("dataset_read")
    results: dict = {}
    absolute: dict = {}
    try:
        for fmt in formats:
            folder = root / fmt
            folder.mkdir(parents=True, exist_ok=True)
            path, track_files = generate(fmt, folder, args.rows)
            reader = fmt.split("_")[0]
            text = fmt.endswith("_txt")
            rows = len(read_dataset(path, reader).tracks)
            times = bench.alternate({"reader": lambda p=path, f=reader: read_dataset(p, f),
                                     "pandas": lambda ps=track_files, w=text: [
                                         pd.read_csv(p, sep=r"\s+", header=None) if w else
                                         pd.read_csv(p) for p in ps]},
                                    repeats=args.repeat, warmup=1)
            res = bench.result(times)
            res["ratios"] = {f"{fmt}:{k}": v for k, v in res["ratios"].items()}
            best, median = res["sides"]["reader"]["best_s"], res["sides"]["reader"]["median_s"]
            res["rows"] = rows
            res["track_files_mb"] = round(sum(p.stat().st_size for p in track_files) / 2**20, 1)
            res["rows_per_s"] = {"best": rows / best, "median": rows / median}
            absolute[fmt] = {"rows_per_s_median": rows / median, "minimum": ROWS_PER_S,
                             "met": rows / median >= ROWS_PER_S}
            results[fmt] = res
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    bench.print(results, extra={"absolute_targets": absolute,
                                       "absolute_targets_met": all(v["met"] for v in
                                                                   absolute.values()),
                                       "rows_requested": args.rows})
    return 0 if all(v["met"] for v in absolute.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
