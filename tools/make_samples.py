"""Regenerate the bundled short SYNTHETIC samples in scenarios/samples/<site>/.

Each sample is ``[synthesize] sample_seconds`` long (>= 60 s) at ``sample_demand_scale`` of the
scenario's demand, written with the default noise and seed through the site's built network,
so that the samples of both sites stay <= 15 MB together (checked here).
Usage: python tools/make_samples.py [intersection_a expressway_a]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from citysim_twin.console import setup_logging
from citysim_twin.scenario import load_scenario
from citysim_twin.synth.config import load_synth_config
from citysim_twin.synth.synthesize import synthesize

SITES = ("intersection_a", "expressway_a")
BUDGET_BYTES = 15_000_000


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sites", nargs="*", metavar="SITE",
                        help=f"sites to regenerate (default: {' '.join(SITES)})")
    args = parser.parse_args(argv)
    unknown = sorted(set(args.sites) - set(SITES))
    if unknown:
        parser.error(f"no bundled sample for {', '.join(unknown)} (sites: {', '.join(SITES)})")
    setup_logging(0)
    for site in args.sites or SITES:
        sc = load_scenario(site)
        cfg = load_synth_config(sc)
        if cfg.sample_seconds < 60:
            raise SystemExit(f"{site}: sample_seconds must be >= 60")
        synthesize(sc, sc.sample_dir, minutes=cfg.sample_seconds / 60.0,
                   demand_scale=cfg.sample_demand_scale, compresslevel=9)
        print(f"{site}: {folder_bytes(sc.sample_dir) / 1e6:.2f} MB in {sc.sample_dir}")
    total = sum(folder_bytes(load_scenario(s).sample_dir) for s in SITES
                if load_scenario(s).sample_dir.is_dir())
    print(f"total {total / 1e6:.2f} MB (budget {BUDGET_BYTES / 1e6:.2f} MB)")
    return 0 if total <= BUDGET_BYTES else 1


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
