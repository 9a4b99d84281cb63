"""Regenerate the OSM-format RECONSTRUCTIONS in networks/<site>/ from the lane polygons.

    python tools/make_reconstruction_osm.py [SITE ...]     (default: intersection_a expressway_a)

Reads networks/<site>/reconstruction.toml and the scenario's lane polygons and georeference;
writes networks/<site>/<output> deterministically (same inputs -> same bytes). The generated
files are committed; the build never runs this script.
"""

from __future__ import annotations

import sys

from citysim_twin.network.reconstruction import write_reconstruction

DEFAULT_SITES = ("intersection_a", "expressway_a")


def main(argv: list[str]) -> int:
    for site in argv or DEFAULT_SITES:
        path = write_reconstruction(site)
        sys.stdout.write(f"{site}: wrote {path}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
