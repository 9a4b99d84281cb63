"""Reading a SUMO ``.net.xml`` (lxml, read only): location, lanes, connections, traffic lights.

Only what the build needs: net offset, non-internal lanes with their shapes and widths,
``<connection>`` elements that a traffic light controls (with link index and turn direction),
and counts for the report.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lxml import etree

from citysim_twin.errors import UserInputError


@dataclass(frozen=True)
class NetLane:
    """A lane: id, edge id (``:…`` for internal lanes inside junctions), index (0 = rightmost),
    shape (N,2) [net m], width [m], speed [m/s]."""

    id: str
    edge: str
    index: int
    shape: np.ndarray
    width: float
    speed: float


@dataclass(frozen=True)
class TlsLink:
    """A signal-controlled connection: tls id, link index, from/to edge and lane, SUMO ``dir``."""

    tls: str
    link_index: int
    from_edge: str
    to_edge: str
    from_lane: int
    to_lane: int
    direction: str


def parse_shape(text: str) -> np.ndarray:
    """SUMO shape attribute ``"x,y x,y ..."`` → (N,2) float array."""
    return np.array([[float(v) for v in p.split(",")[:2]] for p in text.split()], float)


@dataclass
class NetSummary:
    """The parts of a net the build uses. ``lanes`` are the normal lanes, ``internal_lanes``
    those inside junctions."""

    net_offset: tuple[float, float]
    lanes: list[NetLane]
    links: list[TlsLink]
    edges: int
    junctions: int
    tls_ids: list[str]
    edge_nodes: dict[str, tuple[str, str]]
    internal_lanes: list[NetLane] = field(default_factory=list)

    def lane(self, lane_id: str) -> NetLane:
        return self._by_id[lane_id]

    def __post_init__(self):
        self._by_id = {lane.id: lane for lane in self.lanes}

    def edge_lanes(self, edge: str) -> list[NetLane]:
        return sorted((ln for ln in self.lanes if ln.edge == edge), key=lambda ln: ln.index)


@dataclass(frozen=True)
class NetLocation:
    """A net's ``<location>``: ``proj`` (projParameter), ``net_offset`` [m] and every attribute."""

    proj: str
    net_offset: tuple[float, float]
    attrib: dict[str, str]


def read_location(path: str | Path) -> NetLocation:
    """The ``<location>`` element near the top of a net, without parsing the rest."""
    try:
        for _event, elem in etree.iterparse(str(path), events=("start",), tag="location"):
            attrib = dict(elem.attrib)
            ox, oy = (float(v) for v in attrib.get("netOffset", "0,0").split(","))
            return NetLocation(attrib.get("projParameter", "!"), (ox, oy), attrib)
    except (OSError, etree.XMLSyntaxError, ValueError) as exc:
        raise UserInputError(f"{path}: cannot read the network's <location>: {exc}") from None
    raise UserInputError(f"{path}: no <location> element; not a SUMO network")


def read_net(path: str | Path) -> NetSummary:
    """Parse a .net.xml into a :class:`NetSummary`."""
    tree = etree.parse(str(path))
    root = tree.getroot()
    loc = root.find("location")
    off = tuple(float(v) for v in loc.get("netOffset", "0,0").split(",")) if loc is not None \
        else (0.0, 0.0)
    lanes: list[NetLane] = []
    internal: list[NetLane] = []
    edge_nodes: dict[str, tuple[str, str]] = {}
    n_edges = 0
    for edge in root.iter("edge"):
        is_internal = edge.get("function") == "internal"
        if not is_internal:
            n_edges += 1
            edge_nodes[edge.get("id")] = (edge.get("from"), edge.get("to"))
        for lane in edge.iter("lane"):
            (internal if is_internal else lanes).append(NetLane(
                id=lane.get("id"), edge=edge.get("id"), index=int(lane.get("index")),
                shape=parse_shape(lane.get("shape")), width=float(lane.get("width", 3.2)),
                speed=float(lane.get("speed", 13.89)),
            ))
    junctions = sum(1 for j in root.iter("junction") if j.get("type") != "internal")
    links = [
        TlsLink(c.get("tl"), int(c.get("linkIndex")), c.get("from"), c.get("to"),
                int(c.get("fromLane")), int(c.get("toLane")), c.get("dir"))
        for c in root.iter("connection") if c.get("tl") is not None
    ]
    tls_ids = sorted({tl.get("id") for tl in root.iter("tlLogic")})
    return NetSummary((off[0], off[1]), lanes, links, n_edges, junctions, tls_ids, edge_nodes,
                      internal)


@dataclass(frozen=True)
class NetConnection:
    """A ``<connection>`` between normal edges: from/to edge and lane, SUMO ``dir``, the first
    internal lane it runs on (``via``, "" when none) and its traffic light ("" when none)."""

    from_edge: str
    to_edge: str
    from_lane: int
    to_lane: int
    direction: str
    via: str
    tls: str


def read_connections(path: str | Path) -> list[NetConnection]:
    """The connections between normal edges of a .net.xml (internal ones left out)."""
    root = etree.parse(str(path)).getroot()
    return [NetConnection(c.get("from"), c.get("to"), int(c.get("fromLane")),
                          int(c.get("toLane")), c.get("dir", ""), c.get("via", ""),
                          c.get("tl", ""))
            for c in root.iter("connection") if not c.get("from", ":").startswith(":")]
