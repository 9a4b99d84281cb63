"""Synthetic background demand for co-simulation on any network: flows between fringe edges.

Used by ``citysim-twin cosim --mode flows`` (no recording needed) and by the co-simulation tests
and benchmark. The traffic is SYNTHETIC (uniform flows, routed by SUMO at insertion), not a
replay of the site's recording; the route file says so in a comment.
"""

from __future__ import annotations

from pathlib import Path

import sumolib

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import atomic_write_text


def fringe_flows(
    net_file: str | Path,
    out_file: str | Path,
    *,
    veh_per_hour: float = 3600.0,
    begin: float = 0.0,
    end: float = 36000.0,
    vclass: str = "passenger",
) -> Path:
    """Write ``<flow>``s from every entering fringe edge to every leaving one [veh/h total].

    Pairs whose edges join the same two nodes (U-turns) are left out; SUMO routes each flow at
    insertion. Deterministic: regular spacing (``vehsPerHour``), sorted ids.
    """
    net = sumolib.net.readNet(str(net_file))
    sources, sinks = [], []
    for edge in net.getEdges():
        if edge.isSpecial() or not edge.allows(vclass):
            continue
        a, b = edge.getFromNode(), edge.getToNode()
        if all(e.getFromNode() is b for e in a.getIncoming()):  # dead end (or only the U-turn)
            sources.append(edge)
        if all(e.getToNode() is a for e in b.getOutgoing()):
            sinks.append(edge)
    pairs = [
        (a, b)
        for a in sorted(sources, key=lambda e: e.getID())
        for b in sorted(sinks, key=lambda e: e.getID())
        if {a.getFromNode().getID(), a.getToNode().getID()}
        != {b.getFromNode().getID(), b.getToNode().getID()}
        and net.getShortestPath(a, b)[0] is not None
    ]
    if not pairs:
        raise UserInputError(f"{net_file}: no fringe-to-fringe route for vClass {vclass}")
    rate = veh_per_hour / len(pairs)
    lines = [
        ("<!-- SYNTHETIC background demand (uniform fringe-to-fringe flows) written by "
         "citysim-twin for co-simulation; not a replay of any recording -->"),
        "<routes>",
        f'    <vType id="background" vClass="{vclass}"/>',
    ]
    for i, (a, b) in enumerate(pairs):
        lines.append(
            f'    <flow id="bg{i:03d}" type="background" begin="{begin:g}" end="{end:g}" '
            f'from="{a.getID()}" to="{b.getID()}" vehsPerHour="{rate:.6f}" '
            'departLane="best" departSpeed="max"/>'
        )
    lines.append("</routes>")
    return atomic_write_text(out_file, "\n".join(lines) + "\n")
