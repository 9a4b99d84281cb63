"""Network build speed: ``citysim-twin build intersection_a`` cold (fresh process, empty cache).

* **build**: the full CLI build in a new Python process (import, netconvert import, lane
  refinement with two extra netconvert runs, tlLogic, 115 200-step libsumo replay check, reports);
* **baseline**: one bare ``netconvert`` import of the same OSM reconstruction with the same options
  (the floor any OSM-based build pays).

Target: build ≤ 30 s cold on this machine. Prints a JSON summary (ratio build / baseline).
Usage: ``python benchmarks/bench_build.py [--repeat 3] [--site intersection_a]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TARGET_S = 30.0


def timed(cmd: list[str], env: dict, cwd: Path) -> float:
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, env=env, cwd=cwd, check=False, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return elapsed


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--site", default="intersection_a")
    args = parser.parse_args()

    from citysim_twin.network import netconvert as nc
    from citysim_twin.network.build import site_inputs
    from citysim_twin.scenario import load_scenario

    scenario = load_scenario(args.site)
    inputs = site_inputs(scenario)
    builds, baselines, report = [], [], {}
    for _ in range(args.repeat):
        with tempfile.TemporaryDirectory() as tmp:
            tmp = Path(tmp)
            env = dict(os.environ, CITYSIM_TWIN_CACHE=str(tmp / "cache"))
            builds.append(timed([sys.executable, "-m", "citysim_twin", "-q", "build", args.site,
                                 "--out", str(tmp / "out")], env, tmp))
            report = json.loads((tmp / "out" / args.site / "build_report.json").read_text())
            if inputs.osm is not None:
                extra = [str(o) for o in inputs.settings.get("netconvert_options", [])]
                baselines.append(timed(
                    [nc.netconvert_binary(), "--osm-files", str(inputs.osm), "--proj",
                     scenario.georef.proj4, *nc.OSM_IMPORT_OPTIONS, *extra,
                     "--output-file", str(tmp / "plain.net.xml")], env, tmp))
    build_s = statistics.median(builds)
    summary = {
        "site": args.site,
        "build_cold_s_median": round(build_s, 3),
        "build_cold_s_all": [round(b, 3) for b in builds],
        "baseline_netconvert_import_s_median": round(statistics.median(baselines), 3)
        if baselines else None,
        "ratio_build_to_baseline": round(build_s / statistics.median(baselines), 2)
        if baselines else None,
        "target_s": TARGET_S,
        "meets_target": build_s <= TARGET_S,
        "report_seconds": report.get("seconds"),
        "signal_check_steps": report.get("signal_check", {}).get("steps"),
    }
    sys.stdout.write(json.dumps(summary, indent=2) + "\n")
    return 0 if summary["meets_target"] else 1


if __name__ == "__main__":
    sys.exit(main())
