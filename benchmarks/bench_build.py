"""Network build speed: ``citysim-twin build SITE`` cold (fresh process, empty cache) vs bare netconvert.

* ``build``: the full CLI build in a new Python process (import, netconvert import, lane
  refinement with two extra netconvert runs, tlLogic, the libsumo signal check, reports);
* ``netconvert``: one bare ``netconvert`` import of the same OSM reconstruction with the same
  options (the floor any OSM-based build pays).

The sides alternate (:mod:`harness`, ≥ 5 rounds); the ratio ``build/netconvert`` is the price of
everything the build adds, in bare imports. Target: the build ≤ 30 s cold (an absolute time:
judged on the median here, and only meaningful on a comparable, lightly loaded machine). The
build's own accuracy figures (lane polygons matched, centre-line offsets and widths before →
after the refinement, signal mismatches) are printed from its ``build_report.json``. Prints JSON.
Usage: ``python benchmarks/bench_build.py [--repeats 5] [--site intersection_a]``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from harness import Bench

from citysim_twin.network import netconvert as nc
from citysim_twin.network.build import site_inputs
from citysim_twin.scenario import load_scenario

TARGET_S = 30.0
REPORT_KEYS = ("lanes_matched_fraction_before", "lanes_matched_fraction",
               "lane_offset_mean_m_before", "lane_offset_mean_m", "lane_offset_p95_m_before",
               "lane_offset_p95_m", "width_error_mean_m_before", "width_error_mean_m",
               "signal_mismatch_steps", "signal_check", "signal_check_model_step", "seconds")


def run(cmd: list[str], env: dict, cwd: Path) -> None:
    proc = subprocess.run(cmd, env=env, cwd=cwd, check=False, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", "--repeat", type=int, default=5, help="rounds (≥ 5)")
    parser.add_argument("--site", default="intersection_a")
    args = parser.parse_args()
    bench = Bench("build")
    scenario = load_scenario(args.site)
    inputs = site_inputs(scenario)
    report: dict = {}

    def build() -> None:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp)
            env = dict(os.environ, CITYSIM_TWIN_CACHE=str(work / "cache"))
            run([sys.executable, "-m", "citysim_twin", "-q", "build", args.site,
                 "--out", str(work / "out")], env, work)
            report.update(json.loads((work / "out" / args.site / "build_report.json").read_text()))

    def netconvert() -> None:
        with tempfile.TemporaryDirectory() as tmp:
            extra = [str(o) for o in inputs.settings.get("netconvert_options", [])]
            run([nc.netconvert_binary(), "--osm-files", str(inputs.osm), "--proj",
                 scenario.georef.proj4, *nc.OSM_IMPORT_OPTIONS, *extra,
                 "--output-file", str(Path(tmp) / "plain.net.xml")], dict(os.environ), Path(tmp))

    sides = {"netconvert": netconvert, "build": build} if inputs.osm is not None else {"build": build}
    result = bench.result(bench.alternate(sides, repeats=args.repeats))
    median = result["sides"]["build"]["median_s"]
    extra = {
        "site": args.site,
        "target_s": TARGET_S,
        "build_median_within_target": median <= TARGET_S,
        "build_report": {k: report.get(k) for k in REPORT_KEYS},
        "note": "ratio 'build/netconvert': the cold build costs that many bare netconvert imports",
    }
    code = bench.print({"cold_build": result}, extra)
    return code if median <= TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
