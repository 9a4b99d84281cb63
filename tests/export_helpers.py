"""Shared fixtures' helpers for the export tests: small real networks built with SUMO binaries."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from citysim_twin.geo import tmerc_proj4

DATA = Path(__file__).parent / "data" / "osm"
PASADENA_OSM = DATA / "us_ca_pasadena_i210_flow_map.osm"  # has 113 OSM buildings
PASADENA_CENTRE = (34.1424, -118.17775)  # centre of the extract's <bounds> [deg]


def netconvert_osm(osm: Path, out: Path, lat0: float, lon0: float) -> Path:
    """A real OSM extract → SUMO net in a local tmerc (sidewalks and crossings guessed)."""
    cmd = [shutil.which("netconvert"), "--osm-files", str(osm), "--proj", tmerc_proj4(lat0, lon0),
           "--tls.guess-signals", "--junctions.join", "--osm.sidewalks", "--crossings.guess",
           "--output.original-names", "--no-warnings", "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out


def netgenerate_grid(out: Path, n: int, lanes: int = 2, length: float = 100.0) -> Path:
    """A netgenerate grid of n×n junctions with guessed traffic lights (no projection)."""
    cmd = [shutil.which("netgenerate"), "--grid", "--grid.number", str(n), "--grid.length",
           str(length), "-L", str(lanes), "--tls.guess", "--no-warnings", "-o", str(out)]
    subprocess.run(cmd, check=True, capture_output=True)
    return out
