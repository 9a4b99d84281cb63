"""A user's fitted georeference and the site's bundled map: accuracy, not speed.

Writes the SYNTHETIC real-layout CitySim folder of a site (:mod:`citysim_twin.testing.
real_layout`) twice, with the same vehicles: with Lat/Lon columns from a true georeference
a few metres off the scenario's estimate (the build uses the fitted one), and without Lat/Lon at
the estimate's own scale. For each: ``build SITE --data FOLDER`` then ``replay SITE --data
FOLDER --mode exact`` (fresh cache), and the figures that must not depend on which georeference
the data carries: lane polygons matched by the net, exact-replay lane agreement, vehicles
matched; plus where the build put the map (``build_report.json`` ``georeference.map``). Prints
JSON. Usage: ``python benchmarks/bench_georef_map.py [--site intersection_a] [--segments 3]
[--seconds 6] [--seed 3]``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import os
import sys
import tempfile
from pathlib import Path

from citysim_twin import cli
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.real_layout import write_real_folder


def run(site: str, segments: int, seconds: float, seed: int, root: Path) -> dict:
    """Both folders built and replayed under ``root``: figures by variant."""
    os.environ["CITYSIM_TWIN_CACHE"] = str(root / "cache")
    estimate = load_scenario(site).georef.px_per_m
    variants = {"latlon (fitted)": (None, True), "no latlon (estimate)": (estimate, False)}
    out: dict = {}
    for k, (label, (px_per_m, latlon)) in enumerate(variants.items()):
        folder = write_real_folder(root / f"data{k}", site, segments=segments, seconds=seconds,
                                   seed=seed, px_per_m=px_per_m, latlon=latlon)
        target = root / f"out{k}"
        data = str(folder.root)
        with contextlib.redirect_stdout(sys.stderr):  # the commands' summaries: not the JSON
            if cli.main(["build", site, "--data", data, "--out", str(target)]) != 0:
                raise SystemExit(f"build failed for {label}")
            cli.main(["replay", site, "--data", data, "--mode", "exact", "--out", str(target)])
        build = json.loads((target / site / "build_report.json").read_text(encoding="utf-8"))
        replay = json.loads((target / site / "replay_report.json").read_text(encoding="utf-8"))
        geo = build["georeference"]
        out[label] = {"georeference": geo["source"], "wgs84_fit": geo.get("wgs84_fit"),
                      "map": geo.get("map"),
                      "lanes_matched_fraction": build["lanes_matched_fraction"],
                      "lane_agreement": replay["lane_agreement"],
                      "vehicles_matched": replay["matching"]["vehicles"]}
    return out


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--site", default="intersection_a")
    parser.add_argument("--segments", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=6.0)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args(argv)
    logging.disable(logging.WARNING)
    with tempfile.TemporaryDirectory() as tmp:
        result = run(args.site, args.segments, args.seconds, args.seed, Path(tmp))
    sys.stdout.write(json.dumps({"site": args.site, "segments": args.segments,
                                 "seconds": args.seconds, "seed": args.seed} | result,
                                indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
