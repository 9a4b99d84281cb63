"""Plain OSM build speed and fidelity: ``build --osm FILE --name NAME`` vs a bare netconvert import.

* ``build``: :func:`citysim_twin.network.build_osm_extract` (scan, the build's import, the
  reference import it compares with, the signal / comparison report);
* ``netconvert``: one bare ``netconvert --osm-files X --tls.guess-signals --junctions.join`` of
  the same plain file (what a user would run instead).

The sides alternate (:mod:`harness`, ≥ 5 rounds) on the largest extract of tests/data/osm; the
ratio ``build/netconvert`` is the price of the build in bare imports (the fidelity report costs
one of them). Then every extract of tests/data/osm is built once and its fidelity figures are
printed: OSM signals, controlled fraction, programs of the build and of the bare import.
Prints JSON. Usage: ``python benchmarks/bench_osm_fidelity.py [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

from harness import Bench

from citysim_twin.network import build_osm_extract
from citysim_twin.network import netconvert as nc

OSM_DIR = Path(__file__).resolve().parent.parent / "tests" / "data" / "osm"
TIMED = "us_ca_pasadena_i210_flow_map.osm"


def figures(report: dict) -> dict:
    c = report["osm_comparison"]
    return {"osm_signals": report["osm_signals"],
            "controlled_fraction": report["osm_signals_controlled_fraction"],
            "uncontrolled": sorted(report["osm_signals_uncontrolled"]),
            "at_dead_ends": len(report["osm_signals_at_dead_ends"]),
            "off_road": len(report["osm_signals_off_road"]),
            "programs": c["tls_programs"], "junctions_per_program_max":
            report["junctions_per_program_max"], "drivable_types_lost": c["drivable_types_lost"],
            "km_open_to_cars": c["km_open_to_cars"], "driving_side": report["driving_side"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", "--repeat", type=int, default=5, help="rounds (≥ 5)")
    args = parser.parse_args()
    bench = Bench("osm_fidelity")
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        osm = OSM_DIR / TIMED
        n = iter(range(10**6))

        def build() -> None:
            build_osm_extract(osm, "x", work / f"build{next(n)}")

        def netconvert() -> None:
            out = work / "bare.net.xml"
            nc.run_netconvert(["--osm-files", str(osm), *nc.BARE_OSM_OPTIONS,
                               "--output-file", str(out)], cwd=work, what=str(osm))

        result = bench.result(bench.alternate({"netconvert": netconvert, "build": build},
                                              repeats=args.repeats))
        per_extract = {}
        for path in sorted(OSM_DIR.glob("*.osm*")):
            per_extract[path.name] = figures(build_osm_extract(path, "x", work / path.name))
    return bench.print({"plain_osm_build": result},
                       {"timed_extract": TIMED, "extracts": per_extract,
                        "note": "ratio 'build/netconvert': the plain build costs that many bare "
                                "imports (its own import, the reference import, the report)"})


if __name__ == "__main__":
    sys.exit(main())
