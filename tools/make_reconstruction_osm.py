"""Regenerate the OSM-format RECONSTRUCTIONS in networks/<site>/ from the lane polygons.

    python tools/make_reconstruction_osm.py [SITE ...]     (default: intersection_a expressway_a)

Reads networks/<site>/reconstruction.toml and the scenario's lane polygons and georeference;
writes networks/<site>/<output> deterministically (same inputs -> same bytes). The generated
files are committed; the build never runs this script.
"""

from __future__ import annotations

import argparse
import sys

from citysim_twin.network.reconstruction import write_reconstruction

DEFAULT_SITES = ("intersection_a", "expressway_a")


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sites", nargs="*", metavar="SITE",
                        help=f"sites to regenerate (default: {' '.join(DEFAULT_SITES)})")
    sites = parser.parse_args(argv).sites or list(DEFAULT_SITES)
    unknown = sorted(set(sites) - set(DEFAULT_SITES))
    if unknown:
        parser.error(f"no reconstruction for {', '.join(unknown)} (sites: {', '.join(DEFAULT_SITES)})")
    for site in sites:
        path = write_reconstruction(site)
        sys.stdout.write(f"{site}: wrote {path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
