"""Network building: netconvert runs, OSM reconstructions, lane refinement, signal programs.

Only SUMO *binaries* are run here (netconvert; the signal replay check runs in its own process);
sumolib/lxml read nets. Entry point for other parts: :func:`ensure_network`.
"""

from citysim_twin.network.build import (
    BuiltNetwork,
    build_osm_extract,
    build_site,
    ensure_network,
)

__all__ = ["BuiltNetwork", "build_osm_extract", "build_site", "ensure_network"]
