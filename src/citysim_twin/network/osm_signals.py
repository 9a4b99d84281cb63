"""Which OSM traffic signals a built net controls: OSM node → SUMO junction → traffic light.

netconvert keeps OSM node ids as junction ids; nodes it joins (``--junctions.join``) become one
junction ``cluster_<id>_<id>…`` (the exact members are read from ``--junctions.join-output``,
since long cluster ids are shortened). An OSM signal node counts as **controlled** when

* its own junction (or the cluster it was joined into) is a traffic light, or
* it lies within :data:`SIGNAL_POSITION_M` of the outline of a signalised junction: the signal
  stands on an approach of that intersection (``--tls.guess-signals`` moves such signals to the
  intersection they surround and the signal node itself becomes an ordinary node).

Only signals on a kept road count (a drivable way of a road type the build keeps: a signal on a
footway or a service road the import drops controls no car of the net), and not
those at a dead end of the drivable ways (one way ends there, typically cut by the extract's
edge: no traffic crosses, the intersection it serves is outside the extract, and SUMO builds no
traffic light at a dead end); both kinds are listed apart by OSM id. Positions: the node's WGS84
coordinates in the net's own projection (``projParameter`` + ``netOffset``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree
from pyproj import Transformer
from shapely.geometry import Point, Polygon

from citysim_twin.network.netxml import parse_shape, read_location
from citysim_twin.network.osm_input import OsmSignal

SIGNAL_POSITION_M = 25.0
"""Distance [m] from a signalised junction's outline within which an OSM signal node is one of
its signal positions (netconvert's ``--tls.guess-signals.dist`` default)."""
TLS_TYPES = ("traffic_light", "traffic_light_unregulated", "traffic_light_right_on_red")


@dataclass(frozen=True)
class NetJunction:
    """A (non-internal) junction of a net: id, type, outline (N,2) [net m], traffic lights."""

    id: str
    type: str
    x: float
    y: float
    outline: np.ndarray
    tls: tuple[str, ...]

    @property
    def signalised(self) -> bool:
        return self.type in TLS_TYPES or bool(self.tls)

    def distance(self, x: float, y: float) -> float:
        """Distance [m] from (x, y) to the junction's outline (0 inside; its centre without one)."""
        if len(self.outline) >= 3:
            return float(Polygon(self.outline).distance(Point(x, y)))
        return math.hypot(x - self.x, y - self.y)


@dataclass(frozen=True)
class NetSignals:
    """A net's junctions and traffic-light programs (``tlLogic`` id → junctions it controls)."""

    junctions: dict[str, NetJunction]
    programs: dict[str, tuple[str, ...]]


def read_net_signals(net_path: str | Path) -> NetSignals:
    """Junctions (with the traffic lights of the connections entering them) and programs."""
    root = etree.parse(str(net_path)).getroot()
    edge_to = {e.get("id"): e.get("to") for e in root.iter("edge")
               if e.get("function") != "internal"}
    tls_at: dict[str, set[str]] = {}
    for c in root.iter("connection"):
        tl = c.get("tl")
        node = edge_to.get(c.get("from"))
        if tl is not None and node is not None:
            tls_at.setdefault(node, set()).add(tl)
    junctions = {}
    for j in root.iter("junction"):
        if j.get("type") == "internal":
            continue
        jid = j.get("id")
        shape = j.get("shape")
        outline = parse_shape(shape) if shape else np.zeros((0, 2))
        junctions[jid] = NetJunction(jid, j.get("type", ""), float(j.get("x", 0)),
                                     float(j.get("y", 0)), outline,
                                     tuple(sorted(tls_at.get(jid, ()))))
    programs: dict[str, list[str]] = {tl.get("id"): [] for tl in root.iter("tlLogic")}
    for jid, j in sorted(junctions.items()):
        for tl in j.tls:
            programs.setdefault(tl, []).append(jid)
    return NetSignals(junctions, {k: tuple(v) for k, v in sorted(programs.items())})


def read_join_output(path: str | Path | None) -> dict[str, str]:
    """OSM node id → cluster junction id, from netconvert's ``--junctions.join-output`` file
    (``<join id="cluster_…" nodes="a b c"/>``); empty without the file."""
    if path is None or not Path(path).is_file():
        return {}
    out = {}
    for el in etree.parse(str(path)).getroot().iter("join"):
        for node in (el.get("nodes") or "").split():
            out[node] = el.get("id")
    return out


def cluster_members(junction_id: str) -> list[str]:
    """Node ids named in a ``cluster_a_b_c`` id (without a shortened ``#Nmore`` tail)."""
    if not junction_id.startswith("cluster_"):
        return [junction_id]
    return [p for p in junction_id[len("cluster_"):].split("_") if p and not p.startswith("#")]


def to_net_xy(net_path: str | Path, lon: np.ndarray, lat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """WGS84 [deg] → the net's coordinates [m] (its ``projParameter`` plus ``netOffset``); NaN
    when the net has no projection (``projParameter="!"``)."""
    loc = read_location(net_path)
    if loc.proj in ("", "!"):
        nan = np.full(np.shape(lon), np.nan)
        return nan, nan.copy()
    proj = Transformer.from_crs("EPSG:4326", loc.proj, always_xy=True)
    x, y = proj.transform(np.asarray(lon, float), np.asarray(lat, float))
    return np.asarray(x) + loc.net_offset[0], np.asarray(y) + loc.net_offset[1]


def signal_control(signals: tuple[OsmSignal, ...], net_path: str | Path,
                   join_output: str | Path | None = None,
                   position_m: float = SIGNAL_POSITION_M, net: NetSignals | None = None,
                   kept_kinds: set[str] | None = None) -> dict:
    """Report which OSM signal nodes the net at ``net_path`` controls (see the module doc).

    Keys: ``osm_signals`` (on drivable ways), ``osm_signals_controlled``,
    ``osm_signals_controlled_fraction`` (1.0 without signals), ``osm_signals_uncontrolled``
    (OSM id → why), ``osm_signals_off_road`` (OSM id → the road types through it, none of them
    drivable or in ``kept_kinds``, the ``highway`` values the net has edges of; not counted),
    ``osm_signals_at_dead_ends`` (ids where one drivable way ends, not counted),
    ``osm_signal_junctions`` (OSM id → the junction whose program controls it). ``net``: the
    net's :func:`read_net_signals`, when already read."""
    net = net or read_net_signals(net_path)
    clusters = read_join_output(join_output)
    for jid in net.junctions:
        for member in cluster_members(jid):
            clusters.setdefault(member, jid)
    def kept(s: OsmSignal) -> bool:
        return s.on_drivable_way and (kept_kinds is None or bool(kept_kinds & set(s.road_kinds)))

    road = [s for s in signals if kept(s) and not s.dead_end]
    signalised = [j for j in net.junctions.values() if j.signalised]
    centres = np.array([(j.x, j.y) for j in signalised], float).reshape(-1, 2)
    reach = np.array([np.max(np.hypot(*(j.outline - (j.x, j.y)).T)) if len(j.outline) else 0.0
                      for j in signalised], float)  # outline radius around the centre [m]
    xs, ys = to_net_xy(net_path, np.array([s.lon for s in road]), np.array([s.lat for s in road]))
    controlled: dict[str, str] = {}
    uncontrolled: dict[str, str] = {}
    for s, x, y in zip(road, np.atleast_1d(xs), np.atleast_1d(ys)):
        at = s.id if s.id in net.junctions else clusters.get(s.id)
        own = net.junctions.get(at) if at is not None else None
        if own is not None and own.signalised:
            controlled[s.id] = own.id
            continue
        near = nearest_signalised(signalised, centres, reach, float(x), float(y), position_m)
        if near is not None and near[0] <= position_m:
            controlled[s.id] = near[1]
            continue
        where = (f"junction {own.id} is '{own.type}'" if own is not None
                 else "its node is not a junction of the net")
        gap = f"; nearest signalised junction {near[1]} at {near[0]:.0f} m" if near else \
            "; the net has no signalised junction"
        uncontrolled[s.id] = f"{s.tag}: {where}{gap}"
    n = len(road)
    return {
        "osm_signals": n,
        "osm_signals_controlled": len(controlled),
        "osm_signals_controlled_fraction": round(len(controlled) / n, 4) if n else 1.0,
        "osm_signals_uncontrolled": uncontrolled,
        "osm_signals_off_road": {s.id: ", ".join(s.road_kinds) or "no highway way"
                                 for s in signals if not kept(s)},
        "osm_signals_at_dead_ends": [s.id for s in signals if kept(s) and s.dead_end],
        "osm_signal_junctions": controlled,
    }


def nearest_signalised(signalised: list[NetJunction], centres: np.ndarray, reach: np.ndarray,
                       x: float, y: float, position_m: float) -> tuple[float, str] | None:
    """(distance [m], id) of the signalised junction whose outline is nearest (x, y): the exact
    outline distance for those whose centre may be within ``position_m``, else the nearest centre;
    None without signalised junctions or position."""
    if not signalised or not np.isfinite(x):
        return None
    d_centre = np.hypot(centres[:, 0] - x, centres[:, 1] - y)
    close = np.flatnonzero(d_centre - reach <= position_m)
    if len(close):
        return min((signalised[k].distance(x, y), signalised[k].id) for k in close)
    k = int(np.argmin(d_centre))
    return float(d_centre[k]), signalised[k].id


def program_figures(net_path: str | Path, net: NetSignals | None = None) -> dict:
    """Traffic-light programs of a net: count, junctions per program, and the programs that
    control more than one junction (separate intersections should not share one)."""
    net = net or read_net_signals(net_path)
    shared = {tl: list(js) for tl, js in net.programs.items() if len(js) > 1}
    return {"tls_programs": len(net.programs),
            "junctions_per_program_max": max((len(js) for js in net.programs.values()), default=0),
            "programs_over_several_junctions": shared}
