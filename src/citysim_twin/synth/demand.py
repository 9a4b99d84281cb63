"""Demand of a synthetic recording: routes found on the built network, vehicles drawn from the
known distributions, and the SUMO route file (one IDM vType per vehicle = the ground truth).

Routes: the network's fringe edges (where traffic enters and leaves) are classified from their
geometry — at an intersection by the compass side of the junction they lie on (N/E/S/W, the
side vehicles arrive from / leave to), on a freeway by carriageway direction along the image
X axis (mainline = the fringe edge with the most lanes, the others are ramps). Turning movements
and weaving OD classes then map to shortest paths (sumolib, reading only).

Arrivals are Poisson per route; every vehicle gets its own vType with ``speedDev=0`` and
deterministic IDM parameters, so what SUMO simulates is exactly what ``ground_truth.json`` says.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np
import sumolib
from sumolib.net.edge import Edge

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.synth.config import (
    APPROACHES,
    IDM_PARAMS,
    SUMO_VCLASS,
    VEHICLE_CLASSES,
    SynthConfig,
)

log = logging.getLogger(__name__)

@dataclass(frozen=True)
class RouteSpec:
    """One demand stream: an edge sequence and its flow [veh/h]."""

    route_id: str
    edges: tuple[str, ...]
    flow_vph: float
    label: str  # e.g. "N-left" or "NB-on_off"
    speed_limits_mps: tuple[float, ...] = ()  # per edge; desired speed = speedFactor × limit


@dataclass(frozen=True)
class VehicleSpec:
    """One synthetic vehicle: its ground truth (type, size, IDM) and planned departure."""

    index: int
    sumo_id: str
    vclass: str
    length: float
    width: float
    idm: dict[str, float]
    route: RouteSpec
    depart_s: float

    def truth(self) -> dict:
        return {
            "sumo_id": self.sumo_id,
            "type": self.vclass,
            "sumo_vclass": SUMO_VCLASS[self.vclass],
            "length_m": self.length,
            "width_m": self.width,
            "idm": dict(self.idm),
            "movement": self.route.label,
            "route": list(self.route.edges),
            "planned_depart_s": self.depart_s,
        }


def _bearing(dx: float, dy: float) -> float:
    """Compass bearing [deg] of a SUMO-frame vector (x east, y north)."""
    return math.degrees(math.atan2(dx, dy)) % 360.0


def _fringe_edges(net) -> tuple[list, list]:
    """(sources, sinks): passenger edges where traffic enters / leaves the network."""
    sources, sinks = [], []
    for e in net.getEdges(withInternal=False):
        if not e.allows("passenger") or e.getFunction() == "internal":
            continue
        frm, to = e.getFromNode(), e.getToNode()
        if all(i.getFromNode() is to for i in frm.getIncoming()):
            sources.append(e)
        if all(o.getToNode() is frm for o in to.getOutgoing()):
            sinks.append(e)
    return sources, sinks


def _side(node_xy, centre_xy) -> int:
    """Compass side (0 N, 1 E, 2 S, 3 W) of a point around the junction centre."""
    b = _bearing(node_xy[0] - centre_xy[0], node_xy[1] - centre_xy[1])
    return int(((b + 45.0) % 360.0) // 90.0)


def _rank(edge) -> tuple:
    return (edge.getLaneNumber(), edge.getSpeed(), edge.getLength(), edge.getID())


def intersection_routes(net, georef: Georeference, cfg: SynthConfig) -> list[RouteSpec]:
    """Routes for the turning-movement volumes: one main source and sink edge per leg."""
    centre = tuple(float(v) for v in georef.local_to_sumo(0.0, 0.0))
    sources, sinks = _fringe_edges(net)
    best_src: dict[int, Edge] = {}
    best_snk: dict[int, Edge] = {}
    for e in sources:
        s = _side(e.getFromNode().getCoord(), centre)
        if s not in best_src or _rank(e) > _rank(best_src[s]):
            best_src[s] = e
    for e in sinks:
        s = _side(e.getToNode().getCoord(), centre)
        if s not in best_snk or _rank(e) > _rank(best_snk[s]):
            best_snk[s] = e
    routes = []
    for a_name, movs in sorted(cfg.volumes.items()):
        a = APPROACHES.index(a_name)
        for mov, q in sorted(movs.items()):
            if q <= 0:
                continue
            d = _turn_destination(a, mov)
            if a not in best_src or d not in best_snk:
                raise UserInputError(
                    f"network has no entry edge on the {a_name} side or no exit edge on the "
                    f"{APPROACHES[d]} side for the {a_name}-{mov} volume; check the built network"
                )
            path, _ = net.getShortestPath(best_src[a], best_snk[d])
            if not path:
                raise UserInputError(
                    f"no route for {a_name}-{mov}: {best_src[a].getID()} → {best_snk[d].getID()}"
                )
            routes.append(RouteSpec(
                route_id=f"{a_name}_{mov}", edges=tuple(e.getID() for e in path),
                flow_vph=q * cfg.demand_scale, label=f"{a_name}-{mov}",
                speed_limits_mps=tuple(round(e.getSpeed(), 3) for e in path),
            ))
    return routes


def _turn_destination(origin_side: int, movement: str) -> int:
    """Exit side of a movement arriving from ``origin_side`` (0 N, 1 E, 2 S, 3 W; driving right).

    From the north (heading south) a left turn heads east, a right turn west.
    """
    return {"through": (origin_side + 2) % 4, "left": (origin_side + 1) % 4,
            "right": (origin_side + 3) % 4}[movement]


def _direction_name(bearing: float) -> str:
    return ("NB", "EB", "SB", "WB")[int(((bearing + 45.0) % 360.0) // 90.0)]


def _edge_bearing(edge, at_start: bool) -> float:
    shape = edge.getShape()
    (x0, y0), (x1, y1) = (shape[0], shape[1]) if at_start else (shape[-2], shape[-1])
    return _bearing(x1 - x0, y1 - y0)


def freeway_routes(net, georef: Georeference, cfg: SynthConfig) -> list[RouteSpec]:
    """Routes for the weaving OD flows: mainline / on-ramp origins × mainline / off-ramp exits.

    A fringe edge belongs to the carriageway whose direction (image +X or −X) its travel
    direction is closest to; per carriageway the edge with the most lanes is the mainline.
    """
    axis = georef.image_x_bearing_deg
    sources, sinks = _fringe_edges(net)

    def carriageway(b: float) -> str:
        diff = abs((b - axis + 180.0) % 360.0 - 180.0)
        return _direction_name(axis if diff <= 90.0 else axis + 180.0)

    groups: dict[str, dict[str, list]] = {}
    for e in sources:
        groups.setdefault(carriageway(_edge_bearing(e, True)), {"src": [], "snk": []})["src"].append(e)
    for e in sinks:
        groups.setdefault(carriageway(_edge_bearing(e, False)), {"src": [], "snk": []})["snk"].append(e)
    routes = []
    for direction, flows in sorted(cfg.flows.items()):
        g = groups.get(direction)
        if not g or not g["src"] or not g["snk"]:
            raise UserInputError(
                f"network has no {direction} carriageway entry/exit for the synthesize flows"
            )
        src = sorted(g["src"], key=_rank, reverse=True)
        snk = sorted(g["snk"], key=_rank, reverse=True)
        origins = {"main": src[:1], "on": src[1:]}
        exits = {"main": snk[:1], "off": snk[1:]}
        for key, q in sorted(flows.items()):
            if q <= 0:
                continue
            o_kind, d_kind = key.split("_")
            pairs = []
            for o in origins[o_kind]:
                for d in exits[d_kind]:
                    path, _ = net.getShortestPath(o, d)
                    if path:
                        pairs.append(path)
            if not pairs:
                raise UserInputError(
                    f"no {direction} route for flow '{key}' ({q:g} veh/h): the network has no "
                    f"connected {o_kind} entry → {d_kind} exit; set it to 0 or fix the network"
                )
            for i, path in enumerate(pairs):
                routes.append(RouteSpec(
                    route_id=f"{direction}_{key}_{i}", edges=tuple(e.getID() for e in path),
                    flow_vph=q * cfg.demand_scale / len(pairs), label=f"{direction}-{key}",
                    speed_limits_mps=tuple(round(e.getSpeed(), 3) for e in path),
                ))
    return routes


def find_routes(net_file: str | Path, georef: Georeference, cfg: SynthConfig) -> list[RouteSpec]:
    """Demand streams of ``cfg`` on the network ``net_file``."""
    net = sumolib.net.readNet(str(net_file), withInternal=False)
    if cfg.kind == "intersection":
        return intersection_routes(net, georef, cfg)
    return freeway_routes(net, georef, cfg)


def _draw(rng: np.random.Generator, dist, n: int) -> np.ndarray:
    """n draws of a fixed value or a truncated normal [mean, sd, min, max] (rejection)."""
    if not isinstance(dist, list):
        return np.full(n, float(dist))
    mean, sd, lo, hi = (float(v) for v in dist)
    out = rng.normal(mean, sd, n) if sd > 0 else np.full(n, mean)
    bad = (out < lo) | (out > hi)
    while bad.any():
        out[bad] = rng.normal(mean, sd, int(bad.sum()))
        bad = (out < lo) | (out > hi)
    return out


def draw_vehicles(routes: list[RouteSpec], cfg: SynthConfig, until_s: float) -> list[VehicleSpec]:
    """Poisson arrivals on every route over [0, until_s) [s] and per-vehicle ground truth."""
    rng = np.random.default_rng(cfg.seed)
    arrivals: list[tuple[float, int]] = []
    for r_idx, r in enumerate(routes):
        rate = r.flow_vph / 3600.0
        if rate <= 0:
            continue
        n_max = int(rate * until_s * 1.5 + 20)
        times = np.cumsum(rng.exponential(1.0 / rate, n_max))
        while times[-1] < until_s:
            times = np.concatenate([times, times[-1] + np.cumsum(rng.exponential(1.0 / rate, n_max))])
        arrivals += [(float(round(x, 2)), r_idx) for x in times[times < until_s]]
    arrivals.sort()
    n = len(arrivals)
    classes = np.array(list(cfg.mix))
    shares = np.array([cfg.mix[c] for c in classes])
    vclass = rng.choice(classes, size=n, p=shares / shares.sum()) if n else np.array([])
    per_class: dict[str, dict[str, np.ndarray]] = {}
    for c in VEHICLE_CLASSES:
        k = int(np.sum(vclass == c))
        draws = {p: _draw(rng, cfg.dimensions[c][p], k) for p in ("length", "width")}
        draws |= {p: _draw(rng, cfg.idm[c][p], k) for p in IDM_PARAMS}
        per_class[c] = draws
    cursor = {c: 0 for c in VEHICLE_CLASSES}
    vehicles = []
    for i, ((t, r_idx), c) in enumerate(zip(arrivals, vclass)):
        j = cursor[c]
        cursor[c] += 1
        d = per_class[c]
        vehicles.append(VehicleSpec(
            index=i, sumo_id=str(i), vclass=str(c),
            length=round(float(d["length"][j]), 3), width=round(float(d["width"][j]), 3),
            idm={p: round(float(d[p][j]), 4) for p in IDM_PARAMS},
            route=routes[r_idx], depart_s=t,
        ))
    return vehicles


def routes_xml(routes: list[RouteSpec], vehicles: list[VehicleSpec], cfg: SynthConfig) -> str:
    """SUMO route file: one vType per vehicle (IDM, speedDev 0), named routes, vehicles by depart."""
    lc = {"lcSigma": 0.0} | {k: v for k, v in sorted(cfg.lane_change.items())}
    lc_attrs = " ".join(f'{k}="{v:g}"' for k, v in lc.items())
    lines = ["<routes>"]
    for r in routes:
        lines.append(f'  <route id={quoteattr(r.route_id)} edges="{" ".join(r.edges)}"/>')
    for v in vehicles:
        p = v.idm
        lines.append(
            f'  <vType id="t{v.sumo_id}" vClass="{SUMO_VCLASS[v.vclass]}" carFollowModel="IDM" '
            f'length="{v.length:.3f}" width="{v.width:.3f}" accel="{p["accel"]:.4f}" '
            f'decel="{p["decel"]:.4f}" emergencyDecel="9" tau="{p["tau"]:.4f}" '
            f'minGap="{p["minGap"]:.4f}" delta="{p["delta"]:.4f}" '
            f'speedFactor="{p["speedFactor"]:.4f}" speedDev="0" maxSpeed="40" {lc_attrs}/>'
        )
        lines.append(
            f'  <vehicle id="{v.sumo_id}" type="t{v.sumo_id}" route={quoteattr(v.route.route_id)} '
            f'depart="{v.depart_s:.2f}" departLane="best" departSpeed="max" departPos="base"/>'
        )
    lines.append("</routes>\n")
    return "\n".join(lines)
