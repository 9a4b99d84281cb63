"""Lane-count patches: give an edge the number of lanes its polygons show, with pockets.

When an extract's ``lanes`` tag disagrees with the polygons (say 4 lanes mapped, 6 measured), the
edge gets the measured count inside the drone frame. If the edge reaches far beyond the frame
(more than :data:`POCKET_SPLIT_M` beyond the polygons), it is split near the frame so that the part
outside keeps the mapped count: lanes appear (or vanish) as turn pockets where the polygons show
them. The kept lanes are those laterally nearest the mapped ones.

Changing lane counts invalidates the edge's connections and its junction's signal program, so
this step round-trips the net through plain XML (``--plain-output-prefix``), edits the edges,
drops the connections touching them (netconvert guesses new ones) and the old signal programs
(the signal step writes the program from the log), and rebuilds the net.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lxml import etree

from citysim_twin.geo import Georeference
from citysim_twin.network import netconvert as nc
from citysim_twin.network.geometry import DIRECTION_TOL_DEG, nearest_on_polyline, strip_in_net
from citysim_twin.network.netxml import NetSummary

COUNT_RADIUS_M = 5.0
"""A polygon sample belongs to an edge when a lane of it (same direction) is this close [m]."""
MIN_SAMPLES = 3
POCKET_SPLIT_M = 40.0
"""An edge reaching this far beyond its polygons keeps its mapped count out there [m]."""
POCKET_MARGIN_M = 10.0


@dataclass
class LaneCountChange:
    """One edge whose lane count changes: mapped → measured, and the pocket splits."""

    edge: str
    mapped: int
    measured: int
    polygons: list[int]
    splits: list[tuple[float, list[int]]]  # (position along the edge [m], lanes kept after it)

    def describe(self) -> dict:
        return {"edge": self.edge, "mapped_lanes": self.mapped, "measured_lanes": self.measured,
                "polygons": self.polygons,
                "pocket_splits": [{"pos_m": round(p, 2), "lanes": lanes}
                                  for p, lanes in self.splits]}


def _keep_nearest(candidates: np.ndarray, targets: np.ndarray) -> list[int]:
    """Indices into ``candidates`` (lateral positions) nearest to each target, unique, sorted."""
    from scipy.optimize import linear_sum_assignment  # noqa: PLC0415 (scipy: ~0.4-0.7 s: CLI start-up)

    cost = np.abs(candidates[:, None] - targets[None, :])
    rows, _ = linear_sum_assignment(cost)
    return sorted(int(r) for r in rows)


def lane_count_changes(strips, directions, net: NetSummary, georef: Georeference
                       ) -> list[LaneCountChange]:
    """Edges whose lane count differs from the number of polygons running along them."""
    cos_tol = math.cos(math.radians(DIRECTION_TOL_DEG))
    per_edge: dict[str, dict[int, np.ndarray]] = {}
    for s in strips:
        d = directions.get(s.index)
        if d is None:
            continue
        centre, _ = strip_in_net(s, georef)
        tip = np.array(georef.site_to_sumo(*(s.midpoint + d)))
        base = np.array(georef.site_to_sumo(*s.midpoint))
        want = (tip - base) / np.linalg.norm(tip - base)
        best = np.full(len(centre), np.inf)
        owner = np.full(len(centre), "", dtype=object)
        for lane in net.lanes:
            hit = nearest_on_polyline(centre, lane.shape)
            ok = hit.interior & (hit.distance < COUNT_RADIUS_M) & (hit.tangent @ want > cos_tol)
            better = ok & (hit.distance < best)
            best[better] = hit.distance[better]
            owner[better] = lane.edge
        for edge in set(owner[owner != ""]):
            mask = owner == edge
            if mask.sum() >= MIN_SAMPLES:
                per_edge.setdefault(edge, {})[s.index] = centre[mask]
    changes = []
    for edge, by_strip in sorted(per_edge.items()):
        lanes = net.edge_lanes(edge)
        mapped, measured = len(lanes), len(by_strip)
        if mapped == measured:
            continue
        mid = lanes[len(lanes) // 2].shape
        length = float(np.sum(np.linalg.norm(np.diff(mid, axis=0), axis=1)))
        pts = np.vstack(list(by_strip.values()))
        st = nearest_on_polyline(pts, mid).station
        a, b = float(st.min()), float(st.max())
        # lateral positions (left of travel) of mapped lanes and of the polygons near the frame
        hit = nearest_on_polyline(np.array([ln.shape[len(ln.shape) // 2] for ln in lanes]), mid)
        n = np.c_[-hit.tangent[:, 1], hit.tangent[:, 0]]
        ref = hit.foot[0]
        mapped_lat = np.einsum("ij,ij->i", np.array([ln.shape[len(ln.shape) // 2]
                                                     for ln in lanes]) - ref, n)
        strip_lat = np.sort([float(np.mean((c - ref) @ n[0])) for c in by_strip.values()])
        total = max(mapped, measured)
        full = strip_lat if measured >= mapped else np.sort(mapped_lat)
        inside = list(range(total)) if measured >= mapped else _keep_nearest(full, strip_lat)
        outside = _keep_nearest(full, np.sort(mapped_lat)) if measured >= mapped else \
            list(range(total))
        splits: list[tuple[float, list[int]]] = []
        if a > POCKET_SPLIT_M:  # the edge starts well before the polygons: pocket near them
            splits += [(0.0, outside), (max(1.0, a - POCKET_MARGIN_M), inside)]
        else:
            splits.append((0.0, inside))
        if length - b > POCKET_SPLIT_M:
            splits.append((min(length - 1.0, b + POCKET_MARGIN_M), outside))
        changes.append(LaneCountChange(edge, mapped, measured, sorted(by_strip), splits))
    return changes


def apply_lane_counts(net_path: Path, changes: list[LaneCountChange], work: Path, site: str
                      ) -> Path:
    """Round-trip ``net_path`` through plain XML with the lane counts changed; returns the net."""
    prefix = work / f"{site}.plain"
    nc.run_netconvert(["--sumo-net-file", net_path.name, "--plain-output-prefix", prefix.name],
                      cwd=work, what=f"plain export of {net_path.name}")
    by_edge = {c.edge: c for c in changes}
    parser = etree.XMLParser(remove_comments=True)  # the export's header holds date and paths
    edg = etree.parse(str(prefix) + ".edg.xml", parser)
    for el in edg.getroot().iter("edge"):
        change = by_edge.get(el.get("id"))
        if change is None:
            continue
        total = max(change.mapped, change.measured)
        el.set("numLanes", str(total))
        for lane in list(el.iter("lane")):
            if int(lane.get("index")) >= total or change.measured != change.mapped:
                el.remove(lane)  # lane-specific attributes no longer fit
        for k, (pos, lanes) in enumerate(change.splits):
            split = etree.SubElement(el, "split", pos=f"{pos:.2f}",
                                     lanes=" ".join(str(i) for i in lanes))
            if pos > 0:
                split.set("idBefore", change.edge if k <= 1 else f"{change.edge}.p{k - 1}")
                split.set("idAfter", f"{change.edge}.p{k}")
    edg.write(str(prefix) + ".lc.edg.xml", encoding="UTF-8", xml_declaration=True)
    con = etree.parse(str(prefix) + ".con.xml", parser)
    root = con.getroot()
    for el in list(root):
        if el.get("from") in by_edge or el.get("to") in by_edge:
            root.remove(el)
    con.write(str(prefix) + ".lc.con.xml", encoding="UTF-8", xml_declaration=True)
    nod_text = Path(str(prefix) + ".nod.xml").read_text(encoding="utf-8")
    out = work / f"{site}.lanecount.net.xml"
    types = ["--type-files", f"{prefix.name}.typ.xml"] if Path(str(prefix) + ".typ.xml").is_file() \
        else []
    nc.run_netconvert(["--node-files", f"{prefix.name}.nod.xml",
                       "--edge-files", f"{prefix.name}.lc.edg.xml",
                       "--connection-files", f"{prefix.name}.lc.con.xml", *types,
                       "--output-file", out.name], cwd=work, what="lane-count patch")
    nc.make_deterministic(out)
    if not re.search(r"<location ", nod_text):  # pragma: no cover - netconvert always writes it
        raise RuntimeError("plain export lost the location element")
    for suffix in (".nod.xml", ".edg.xml", ".con.xml", ".tll.xml", ".typ.xml", ".netccfg"):
        Path(str(prefix) + suffix).unlink(missing_ok=True)  # keep only the patches (.lc.*)
    return out
