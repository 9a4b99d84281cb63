"""Benchmark: lanes inferred from trajectories — speed on 60 minutes of a site, and accuracy
against the site's real CitySim lane polygons.

**Speed** (default): the site's recording (``--data`` or its 10-minute synthetic sample) is read
once (not timed) and repeated as six segments (60 min, ≈ 5-6 M rows at 30 fps); then alternately
(``benchmarks/harness.py``) the package's inference (:func:`citysim_twin.lane_inference.infer_lanes`
with its roles, pixel polygons and per-lane support on every row) and a plain per-vehicle
baseline: a Python loop over vehicles and their thinned rows that estimates each sample's
direction and bins it into a direction grid (only the first stage of an inference). Target
(issue 22): the package ≤ 60 s on the 60-minute table.

**Accuracy** (``--accuracy``): for each site with a recording, lanes inferred as written and with
σ = 0.3 m position noise and 1 % of rows dropped, compared with the real polygons
(:mod:`citysim_twin.lane_inference.evaluate`). Sites whose scenario has no ``[synthesize]``
section get the straight-through demand of :data:`BENCH_DEMAND` in a scenario copy in the cache
(freeway_b, freeway_c: their networks are built from the polygons); intersection_b has no map to
build a network from, so no sample (reported as such). Prints one JSON object.

**Accuracy on polygon tracks** (``--accuracy --source polygons``): the same comparison on all
five sites with SYNTHETIC tracks that do not come from SUMO: vehicles driven kinematically along
the real polygons' own centre-lines (:mod:`citysim_twin.testing.polygon_tracks`, 10 min, seed 1),
with turns through the junctions and without them (through only). A check of the inference
against real lane geometry with synthetic motion, not a real recording.

``python benchmarks/bench_lanes_infer.py [--site S] [--data DIR] [--repeats N] [--accuracy
[--source sample|polygons [--seed N]]]``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time

import numpy as np
import pandas as pd
from harness import Bench

from citysim_twin import pipeline
from citysim_twin.errors import CitySimTwinError
from citysim_twin.io.lanes import lane_id_at
from citysim_twin.lane_inference import (
    LaneSettings,
    assign_roles,
    evaluate,
    infer_lanes,
    junction_areas,
    movements,
)
from citysim_twin.lane_inference.outputs import contours_px, lane_rings_m
from citysim_twin.paths import cache_dir
from citysim_twin.pipeline.lanes import _reference
from citysim_twin.safety.lanes import lane_roles
from citysim_twin.scenario import load_scenario
from citysim_twin.synth.synthesize import synthesize
from citysim_twin.testing.polygon_tracks import generate as polygon_tracks
from citysim_twin.tracks import TRACK_ID_STRIDE

SITES = ("intersection_a", "intersection_b", "expressway_a", "freeway_b", "freeway_c")
FREEWAY_DEMAND = """
[synthesize]
# lane-inference benchmark only: a SYNTHETIC 10-min sample of a site whose scenario has no
# [synthesize] section (straight through traffic on both carriageways)
seed = 20240613
minutes = 10
warmup_s = 60
segment_minutes = 10
sample_seconds = 60
sample_demand_scale = 0.5

[synthesize.flows.NB]
main_main = 2400

[synthesize.flows.SB]
main_main = 2400
"""
BENCH_DEMAND = {"freeway_b": FREEWAY_DEMAND, "freeway_c": FREEWAY_DEMAND}
"""Demand of the sites whose scenario has none (their networks are built from the polygons)."""
LIMIT_S = 60.0


def hour_table(tracks: pd.DataFrame, copies: int = 6) -> pd.DataFrame:
    """``copies`` segments of the same recording (segment k, track ids offset)."""
    parts = []
    for k in range(copies):
        part = tracks.copy()
        part["segment"] = np.int16(k)
        part["track_id"] = part["car_id"] + k * TRACK_ID_STRIDE
        parts.append(part)
    out = pd.concat(parts, ignore_index=True)
    out.attrs = dict(tracks.attrs)
    return out


def package(tracks: pd.DataFrame, scenario, georef) -> None:
    """The inference as the job runs it, without reading or writing files."""
    result = infer_lanes(tracks)
    assign_roles(result.lanes, scenario.kind)
    result.polygons_px = contours_px(lane_rings_m(result, scenario.kind != "freeway"), georef,
                                     scenario.frame_size_px)
    polys = [p.reshape(-1, 2).astype(float) for p in result.polygons_px[:len(result.lanes)]]
    X, Y = georef.site_to_px(tracks["x"].to_numpy(), tracks["y"].to_numpy())
    lab = lane_id_at(polys, X, Y)
    np.bincount(lab[lab >= 0], minlength=len(polys))


def baseline(tracks: pd.DataFrame, cell_m: float = 2.0, step: int = 6, k: int = 3) -> dict:
    """Per-vehicle Python loop: thinned rows, displacement direction, grid binning."""
    grid: dict[tuple[int, int, int], float] = {}
    for _, v in tracks.groupby(["segment", "track_id"], sort=False):
        frame = v["frame"].to_numpy()
        keep = frame % step == 0
        x = v["x"].to_numpy()[keep]
        y = v["y"].to_numpy()[keep]
        t = v["t"].to_numpy()[keep]
        n = len(x)
        for i in range(n):
            a, b = max(0, i - k), min(n - 1, i + k)
            if b <= a or t[b] <= t[a]:
                continue
            dx, dy = x[b] - x[a], y[b] - y[a]
            dist = math.hypot(dx, dy)
            if dist / (t[b] - t[a]) < 1.5:
                continue
            key = (int(x[i] // cell_m), int(y[i] // cell_m),
                   int((math.atan2(dy, dx) + math.pi) / (2 * math.pi) * 16) % 16)
            grid[key] = grid.get(key, 0.0) + dist / (b - a)
    return grid


def noisy(tracks: pd.DataFrame, sigma: float, drop: float, seed: int = 17) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    out = tracks.copy()
    out["x"] = out["x"] + rng.normal(0.0, sigma, len(out))
    out["y"] = out["y"] + rng.normal(0.0, sigma, len(out))
    out = out[rng.random(len(out)) >= drop].reset_index(drop=True)
    out.attrs = dict(tracks.attrs)
    return out


def with_demand(site: str):
    """(scenario, recording folder or None): the site as bundled when it has a [synthesize]
    section, else a copy with :data:`BENCH_DEMAND` (absolute paths, in the cache) and its own
    10-min SYNTHETIC sample there (generated on first use)."""
    scenario = load_scenario(site)
    if scenario.section("synthesize") or site not in BENCH_DEMAND:
        return scenario, None
    root = cache_dir() / "lanes_bench"
    root.mkdir(parents=True, exist_ok=True)
    text = scenario.path.read_text(encoding="utf-8")
    text = text.replace('"../', f'"{scenario.path.parent.parent.as_posix()}/')
    copy = root / f"{site}.toml"
    copy.write_text(text + BENCH_DEMAND[site], encoding="utf-8")
    scenario = load_scenario(copy)
    sample = root / "samples" / site
    if not (sample / "metadata.json").is_file():
        synthesize(scenario, sample)
    return scenario, sample


def turn_agreement(result, scenario, rec) -> dict:
    """Movements against the sample's ground truth (SYNTHETIC: each vehicle's true movement,
    e.g. ``S-left``): share of the vehicles with an inferred movement whose turn is the true
    one."""
    truth_file = rec.path / "ground_truth.json" if rec.path.is_dir() else None
    if truth_file is None or not truth_file.is_file() or scenario.kind == "freeway":
        return {}
    truth = json.loads(truth_file.read_text(encoding="utf-8"))
    turn_of: dict[int, str] = {}
    for v in truth.get("vehicles", {}).values():
        for seen in v.get("appears_in", []):
            turn_of[int(seen["carId"])] = v["movement"].split("-")[-1]
    assign_roles(result.lanes, scenario.kind)
    result.polygons_px = contours_px(lane_rings_m(result, False), rec.georef)
    polys = [p.reshape(-1, 2).astype(float) for p in result.polygons_px]
    X, Y = rec.georef.site_to_px(result.samples.x, result.samples.y)
    moves = movements(result.samples, lane_id_at(polys, X, Y), result.lanes)
    pairs = [(m.turn, turn_of.get(int(t) % TRACK_ID_STRIDE)) for m in moves for t in m.track_ids]
    known = [(a, b) for a, b in pairs if b is not None]
    return {"movements": len(moves),
            "turn_vehicles": len(known),
            "turn_agreement": sum(a == b for a, b in known) / len(known) if known else None}


def evaluate_site(scenario, result, ref):
    """:func:`evaluate` of ``result`` against the site's reference ``ref`` (rings, ids), the
    polygons clipped by the junction areas (:func:`junction_areas`)."""
    return evaluate(result.lanes, ref[0], ref[1],
                    junctions_m=junction_areas(ref[0], lane_roles(scenario), result.junctions))


def accuracy(sites: list[str], data: str | None) -> dict:
    out: dict = {}
    for site in sites:
        try:
            scenario, sample = with_demand(site)
            rec = pipeline.read_recording(scenario, data if len(sites) == 1 else sample)
        except CitySimTwinError as exc:
            out[site] = {"error": str(exc)}
            continue
        entry: dict = {"recording": rec.label, "rows": len(rec.tracks)}
        for name, (sigma, drop) in {"as_written": (0.0, 0.0),
                                    "noise_0.3m_drop_1pct": (0.3, 0.01)}.items():
            tracks = rec.tracks if sigma == 0 else noisy(rec.tracks, sigma, drop)
            t0 = time.perf_counter()
            result = infer_lanes(tracks, settings=LaneSettings())
            seconds = time.perf_counter() - t0
            ref = _reference(scenario, result, rec.georef)
            fig = {"lanes_inferred": len(result.lanes), "seconds": seconds}
            if ref is not None:
                fig |= evaluate_site(scenario, result, ref).figures()
            fig |= turn_agreement(result, scenario, rec)
            entry[name] = fig
        out[site] = entry
    return out


def accuracy_polygons(sites: list[str], minutes: float = 10.0, seed: int = 1) -> dict:
    """Figures per site on :mod:`~citysim_twin.testing.polygon_tracks` tracks (SYNTHETIC), with
    the junction movements (``with_junction_movements``) and without (``through_only``)."""
    out: dict = {}
    for site in sites:
        scenario = load_scenario(site)
        out[site] = {}
        for variant, moves in (("with_junction_movements", True), ("through_only", False)):
            t0 = time.perf_counter()
            tracks = polygon_tracks(scenario, minutes=minutes, seed=seed,
                                    junction_movements=moves)
            entry: dict = {"recording": tracks.attrs["source"], "rows": len(tracks),
                           "vehicles": int(tracks["track_id"].nunique()),
                           "generate_seconds": time.perf_counter() - t0}
            for name, (sigma, drop) in {"as_written": (0.0, 0.0),
                                        "noise_0.3m_drop_1pct": (0.3, 0.01)}.items():
                rows = tracks if sigma == 0 else noisy(tracks, sigma, drop)
                t0 = time.perf_counter()
                result = infer_lanes(rows, settings=LaneSettings())
                fig = {"lanes_inferred": len(result.lanes), "seconds": time.perf_counter() - t0}
                ref = _reference(scenario, result, scenario.georef)
                if ref is not None:
                    ev = evaluate_site(scenario, result, ref)
                    fig |= ev.figures()
                    fig["width_error_by_polygon_m"] = {
                        str(k): round(v, 3) for k, v in sorted(ev.width_errors.items())}
                    fig["coverage_unmatched"] = {
                        str(k): round(ev.per_polygon[k]["coverage"], 3)
                        for k in sorted(set(ev.reference) - set(ev.matched))}
                entry[name] = fig
            if scenario.kind == "freeway":  # no junction: both variants are the same tracks
                out[site] = {"through_only": entry, "with_junction_movements": entry}
                break
            out[site][variant] = entry
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", help="one site (default: intersection_a; --accuracy: all five)")
    parser.add_argument("--data", help="recording folder (default: the site's sample)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--accuracy", action="store_true")
    parser.add_argument("--source", choices=("sample", "polygons"), default="sample",
                        help="--accuracy on the sites' samples or on SYNTHETIC polygon tracks")
    parser.add_argument("--seed", type=int, default=1,
                        help="--source polygons: the generator's seed (default 1)")
    args = parser.parse_args()
    if args.accuracy and args.source == "polygons":
        sites = [args.site] if args.site else list(SITES)
        json.dump({"benchmark": "lanes_infer_accuracy_polygon_tracks",
                   "seed": args.seed, "sites": accuracy_polygons(sites, seed=args.seed)},
                  sys.stdout, indent=2, sort_keys=True, default=str)
        sys.stdout.write("\n")
        return 0
    if args.accuracy:
        sites = [args.site or "intersection_a"] if args.data else list(SITES)
        json.dump({"benchmark": "lanes_infer_accuracy", "sites": accuracy(sites, args.data)},
                  sys.stdout, indent=2, sort_keys=True, default=str)
        sys.stdout.write("\n")
        return 0
    args.site = args.site or "intersection_a"
    scenario = load_scenario(args.site)
    rec = pipeline.read_recording(scenario, args.data)
    hour = hour_table(rec.tracks)
    bench = Bench("lanes_infer", target={"per_vehicle_loop/package": 1.0})
    times = bench.alternate({"package": lambda: package(hour, scenario, rec.georef),
                             "per_vehicle_loop": lambda: baseline(hour)},
                            repeats=max(1, args.repeats))
    best = min(times["package"])
    extra = {"site": args.site, "recording": rec.label, "rows": len(hour),
             "vehicles": int(hour["track_id"].nunique()), "segments": 6,
             "package_limit_s": LIMIT_S, "package_within_limit": best <= LIMIT_S}
    code = bench.print({"hour": bench.result(times)}, extra=extra)
    return code if best <= LIMIT_S else 1


if __name__ == "__main__":
    sys.exit(main())
