"""What the export needs from a SUMO network, read once with sumolib into flat arrays.

Coordinates are converted from SUMO net coordinates to the export's **local frame**
(local tmerc metres = net − netOffset, see :mod:`citysim_twin.export.frame`) on reading, so every
mesh is built in the frame the USD stage is georeferenced in.
"""

from __future__ import annotations

import gzip
import io
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import sumolib
from lxml import etree

from citysim_twin.errors import UserInputError
from citysim_twin.export.strips import Polylines
from citysim_twin.network.netxml import read_location

log = logging.getLogger(__name__)

RAIL_CLASSES = {"rail", "rail_urban", "rail_electric", "rail_fast", "tram", "cable_car", "subway"}
LANE_KINDS = ("road", "sidewalk", "bike", "rail")


@dataclass(frozen=True)
class NetGeometry:
    """Lanes, junctions, crossings and signal approaches of one net, in local metres.

    Lanes (arrays of length ``n_lanes``): ``lane_ids``, ``lane_edge`` (edge id), ``lane_edge_to`` (its
    to-junction id), ``lane_index``
    (0 = rightmost), ``lane_width`` [m], ``lane_kind`` (one of :data:`LANE_KINDS`),
    ``lane_perm`` (sorted permission string), ``lane_tls`` (lane ends at a traffic light),
    ``lane_change`` (n, 2) bool: passenger cars may change to the left / right lane (SUMO
    ``changeLeft``/``changeRight``; True when unrestricted),
    ``lanes`` (centre-lines, z kept). Junctions: ``junction_ids``, ``junction_type``,
    ``junction_rings`` (outlines), ``junction_z`` [m]. Crossings: ``crossing_ids``,
    ``crossing_width`` [m], ``crossings`` (centre-lines). ``net_offset`` and ``proj`` come from
    the net's ``<location>``; ``bounds`` = (xmin, ymin, xmax, ymax) local [m].
    """

    net_file: Path
    net_offset: tuple[float, float]
    proj: str
    bounds: tuple[float, float, float, float]
    lane_ids: list[str]
    lane_edge: list[str]
    lane_edge_to: list[str]
    lane_index: np.ndarray
    lane_width: np.ndarray
    lane_kind: np.ndarray
    lane_perm: list[str]
    lane_tls: np.ndarray
    lane_change: np.ndarray
    lanes: Polylines
    junction_ids: list[str]
    junction_type: list[str]
    junction_rings: list[np.ndarray]
    junction_z: np.ndarray
    crossing_ids: list[str]
    crossing_width: np.ndarray
    crossings: Polylines

    @property
    def n_lanes(self) -> int:
        return len(self.lane_ids)


def lane_kind(permissions: set[str]) -> str:
    """Surface kind of a lane from its SUMO permissions."""
    if not permissions:
        return "road"
    if permissions <= {"pedestrian"}:
        return "sidewalk"
    if permissions <= {"bicycle", "pedestrian"} and "bicycle" in permissions:
        return "bike"
    if permissions <= RAIL_CLASSES:
        return "rail"
    return "road"


def read_net_geometry(net_file: str | Path) -> NetGeometry:
    """Read ``net_file`` (.net.xml / .net.xml.gz) with sumolib."""
    net_file = Path(net_file)
    if not net_file.is_file():
        raise UserInputError(f"{net_file}: SUMO network file not found")
    try:
        net = sumolib.net.readNet(
            str(net_file), withInternal=False, withPrograms=False, withConnections=False,
            withFoes=False,
        )
    except Exception as exc:  # sumolib raises plain exceptions from the SAX parser
        raise UserInputError(f"{net_file}: not a readable SUMO network ({exc})") from None
    ox, oy = (float(v) for v in net.getLocationOffset())
    proj = read_location(net_file).proj

    lane_ids, lane_edge, lane_to, lane_perm, shapes = [], [], [], [], []
    index, width, kind, tls = [], [], [], []
    for edge in net.getEdges(withInternal=False):
        eid = edge.getID()
        to = edge.getToNode()
        at_tls = to.getType().startswith("traffic_light")
        for lane in edge.getLanes():
            perms = set(lane.getPermissions())
            lane_ids.append(lane.getID())
            lane_edge.append(eid)
            lane_to.append(to.getID())
            lane_perm.append(" ".join(sorted(perms)))
            index.append(lane.getIndex())
            width.append(lane.getWidth())
            kind.append(lane_kind(perms))
            tls.append(at_tls)
            shapes.append(lane.getShape3D())
    lanes = Polylines.from_list(shapes)
    lanes.points[:, 0] -= ox
    lanes.points[:, 1] -= oy

    j_ids, j_type, rings, jz = [], [], [], []
    for node in net.getNodes():
        shape = node.getShape()
        if len(shape) < 3:
            continue
        j_ids.append(node.getID())
        j_type.append(node.getType())
        rings.append(np.asarray(shape, float)[:, :2] - (ox, oy))
        jz.append(node.getCoord3D()[2] if len(node.getCoord3D()) > 2 else 0.0)

    restrictions = _read_change_restrictions(net_file)
    change = np.array([restrictions.get(lid, (True, True)) for lid in lane_ids], bool).reshape(-1, 2)

    c_ids, c_width, c_shapes = _read_crossings(net_file, net)
    crossings = Polylines.from_list(c_shapes)
    crossings.points[:, 0] -= ox
    crossings.points[:, 1] -= oy

    xmin, ymin, xmax, ymax = net.getBoundary()
    log.debug("%s: %d lanes, %d junctions, %d crossings", net_file, len(lane_ids), len(j_ids), len(c_ids))
    return NetGeometry(
        net_file=net_file,
        net_offset=(ox, oy),
        proj=proj,
        bounds=(xmin - ox, ymin - oy, xmax - ox, ymax - oy),
        lane_ids=lane_ids,
        lane_edge=lane_edge,
        lane_edge_to=lane_to,
        lane_index=np.asarray(index, np.int32),
        lane_width=np.asarray(width, float),
        lane_kind=np.asarray(kind, dtype=object),
        lane_perm=lane_perm,
        lane_tls=np.asarray(tls, bool),
        lane_change=change,
        lanes=lanes,
        junction_ids=j_ids,
        junction_type=j_type,
        junction_rings=rings,
        junction_z=np.asarray(jz, float),
        crossing_ids=c_ids,
        crossing_width=np.asarray(c_width, float),
        crossings=crossings,
    )


def _read_change_restrictions(net_file: Path) -> dict[str, tuple[bool, bool]]:
    """Lane-change permissions for passenger cars per lane id, from ``changeLeft``/``changeRight``
    lane attributes (sumolib does not keep them). Only lanes that have either are returned; the
    file is only parsed when it mentions them at all."""
    opener = gzip.open if net_file.suffix == ".gz" else open
    with opener(net_file, "rb") as fh:
        data = fh.read()
    if b"changeLeft" not in data and b"changeRight" not in data:
        return {}
    out = {}
    for _, el in etree.iterparse(io.BytesIO(data), tag="lane"):
        left, right = el.get("changeLeft"), el.get("changeRight")
        if left is not None or right is not None:
            out[el.get("id")] = (_allows_passenger(left), _allows_passenger(right))
        el.clear()
    return out


def _allows_passenger(classes: str | None) -> bool:
    """Whether a SUMO vClass list (None = unrestricted, "all", or names) includes passenger."""
    if classes is None:
        return True
    names = set(classes.split())
    return "all" in names or "passenger" in names


def _read_crossings(net_file: Path, net) -> tuple[list[str], list[float], list]:
    """Pedestrian crossings (``function="crossing"`` edges), which sumolib skips without
    internal edges: one streaming pass over the file, only when the net has any."""
    if not getattr(net, "_crossings_and_walkingAreas", None):
        return [], [], []
    ids, widths, shapes = [], [], []
    for edge in sumolib.xml.parse(str(net_file), "edge"):
        if edge.getAttributeSecure("function", "") != "crossing":
            continue
        for lane in edge.getChild("lane") if edge.hasChild("lane") else []:
            ids.append(lane.id)
            widths.append(float(lane.getAttributeSecure("width", 4.0)))
            pts = [tuple(map(float, p.split(","))) for p in lane.shape.split()]
            shapes.append(pts)
    return ids, widths, shapes
