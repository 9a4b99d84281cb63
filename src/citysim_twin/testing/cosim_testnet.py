"""Test helper (co-simulation tests): a small georeferenced signalised cross intersection.

Built with netconvert from plain XML whose node coordinates are lon/lat (``--proj.plain-geo``)
around the site's origin, projected with the site's local tmerc, so the net carries a real
``<location>`` (netOffset + projParameter) exactly like the site builds. SYNTHETIC geometry.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import sumolib

from citysim_twin.geo import Georeference

ARM_M = 200.0


def build_cross_net(out_dir: Path, georef: Georeference, lanes: int = 2) -> Path:
    """Write ``cross.net.xml`` (4 arms of ``ARM_M`` m, ``lanes`` lanes each way, traffic light)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    local = {"C": (0.0, 0.0), "N": (0.0, ARM_M), "S": (0.0, -ARM_M), "E": (ARM_M, 0.0),
             "W": (-ARM_M, 0.0)}
    nodes = ["<nodes>"]
    for name, (e, n) in local.items():
        lon, lat = georef.local_to_wgs84(e, n)
        kind = "traffic_light" if name == "C" else "priority"
        nodes.append(f'  <node id="{name}" x="{float(lon):.10f}" y="{float(lat):.10f}" type="{kind}"/>')
    nodes.append("</nodes>")
    edges = ["<edges>"]
    for arm in "NSEW":
        edges.append(f'  <edge id="{arm}_in" from="{arm}" to="C" numLanes="{lanes}" speed="13.89"/>')
        edges.append(f'  <edge id="{arm}_out" from="C" to="{arm}" numLanes="{lanes}" speed="13.89"/>')
    edges.append("</edges>")
    (out_dir / "cross.nod.xml").write_text("\n".join(nodes) + "\n")
    (out_dir / "cross.edg.xml").write_text("\n".join(edges) + "\n")
    net = out_dir / "cross.net.xml"
    subprocess.run(
        [sumolib.checkBinary("netconvert"), "-n", str(out_dir / "cross.nod.xml"),
         "-e", str(out_dir / "cross.edg.xml"), "--proj.plain-geo", "true",
         "--proj", georef.proj4, "--no-turnarounds", "true", "-o", str(net)],
        check=True, capture_output=True,
    )
    return net
