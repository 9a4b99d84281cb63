"""Shared inputs of the replay tests: a netgenerate grid with signals and SYNTHETIC ground truth.

The ground truth is SUMO driving random routes freely, recorded as canonical tracks (see
``citysim_twin.replay.groundtruth``), so routes, lanes and signal states are known exactly.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import sumolib

from citysim_twin.geo import Georeference

GEOREF = Georeference(
    origin_lat=28.6, origin_lon=-81.2, ft_per_px=0.14, rotation_rad=0.3,
    translation_m=(-50.0, 20.0),
).with_net_offset((12.5, -7.25))
"""A rotated, translated site frame: exercises every transform between site and SUMO."""


def grid_network(folder: Path) -> Path:
    """3×3 grid, 2 lanes per direction, 120 m blocks, traffic lights at the inner junctions."""
    net = folder / "grid.net.xml"
    if not net.is_file():
        subprocess.run(
            [sumolib.checkBinary("netgenerate"), "--grid", "--grid.number", "3",
             "--grid.length", "120", "--default.lanenumber", "2", "--tls.guess", "true",
             "--no-turnarounds", "true", "--offset.x", "12.5", "--offset.y", "-7.25",
             "-o", str(net)],
            check=True, capture_output=True,
        )
    return net
