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
from dataclasses import dataclass, replace
from itertools import pairwise
from pathlib import Path

import numpy as np
from lxml import etree

from citysim_twin.geo import Georeference
from citysim_twin.network import netconvert as nc
from citysim_twin.network.geometry import DIRECTION_TOL_DEG, nearest_on_polyline, strip_in_net
from citysim_twin.network.netxml import NetSummary
from citysim_twin.network.strips import SUB_LANE_STRIDE

COUNT_RADIUS_M = 5.0
"""A polygon sample belongs to an edge when a lane of it (same direction) is this close [m]."""
MIN_SAMPLES = 3
MIN_SHARE = 0.15
MIN_STRETCH_M = 20.0
"""A polygon counts on an edge when at least :data:`MIN_SAMPLES` of its centre-line samples are
nearest that edge's lanes, and they are at least this share of its samples or span this far [m]."""
POCKET_SPLIT_M = 40.0
"""An edge reaching this far beyond its polygons keeps its mapped count out there [m]."""
POCKET_MARGIN_M = 10.0
SUB_LANE_MARGIN_M = 4.0
"""A further lane of a wide polygon ending this far inside the polygon's range ends there [m]."""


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
            # a polygon's end reaching past a junction onto the next edge does not count there
            if mask.sum() >= MIN_SAMPLES and (mask.mean() >= MIN_SHARE
                                              or np.ptp(centre[mask] @ want) >= MIN_STRETCH_M):
                per_edge.setdefault(edge, {})[s.index] = centre[mask]
    for by_strip in per_edge.values():  # a polygon's further lanes count where its lane 0 does
        for i in [i for i in by_strip if i >= SUB_LANE_STRIDE and i % SUB_LANE_STRIDE not in by_strip]:
            del by_strip[i]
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
        if measured >= mapped:  # lanes of a wide polygon that span only part of it
            splits = _sub_lane_splits(splits, by_strip, mid, ref, n[0], a, b, length)
        if length - b > POCKET_SPLIT_M:
            splits.append((min(length - 1.0, b + POCKET_MARGIN_M), outside))
        changes.append(LaneCountChange(edge, mapped, measured, sorted(by_strip), splits))
    return changes


def _sub_lane_splits(splits, by_strip: dict[int, np.ndarray], mid: np.ndarray, ref, normal,
                     a: float, b: float, length: float) -> list[tuple[float, list[int]]]:
    """``splits`` with the polygon-range entry refined where further lanes of a polygon drawn
    several lanes wide (strip index ≥ :data:`SUB_LANE_STRIDE`) cover only part of the edge:
    from each station where the set of lanes changes, the lanes present (ordered right to left
    like the edge's lanes)."""
    order = sorted(by_strip, key=lambda i: float(np.mean((by_strip[i] - ref) @ normal)))
    spans = {i: (float(st.min()), float(st.max()))
             for i in order for st in [nearest_on_polyline(by_strip[i], mid).station]}
    partial = [i for i in order if i >= SUB_LANE_STRIDE
               and (spans[i][0] > a + SUB_LANE_MARGIN_M or spans[i][1] < b - SUB_LANE_MARGIN_M)]
    if not partial:
        return splits
    cuts = sorted({round(min(max(p, a), b), 2) for i in partial for p in spans[i]} | {a, b})
    pieces: list[tuple[float, list[int]]] = []
    for lo, hi in pairwise(cuts):
        if hi - lo < SUB_LANE_MARGIN_M:
            continue
        centre = 0.5 * (lo + hi)
        lanes = [k for k, i in enumerate(order)
                 if i not in partial or spans[i][0] <= centre <= spans[i][1]]
        if pieces and pieces[-1][1] == lanes:
            continue
        pieces.append((lo, lanes))
    k = next(k for k, (_, lanes) in enumerate(splits) if len(lanes) == len(order))
    first = [(splits[k][0], pieces[0][1])] + [(max(1.0, min(p, length - 1.0)), lanes)
                                              for p, lanes in pieces[1:]]
    return splits[:k] + first + splits[k + 1:]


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


# ---- lanes as drawn: how many SUMO lanes one measured polygon becomes -----------------------
NOMINAL_LANE_WIDTH_M = 3.5
"""Lane width used when a site has too few single-lane polygons to measure its own [m]."""
SPLIT_FACTOR = 1.6
"""A polygon wider than this many lane widths (median over its cross-sections) is more than
one lane [-]; each further lane needs one more lane width."""
MIN_SUPPORT_TRACKS = 8
"""Fewest vehicles crossing a polygon's wide part for their lateral spread to count [-]."""
MODE_BIN_M = 0.25
MODE_SMOOTH_M = 0.45
"""Bin width and Gaussian smoothing of the lateral distribution whose peaks count lanes [m]."""
MODE_MIN_HEIGHT = 0.25
"""A peak counts when it reaches this fraction of the highest one [-] ..."""
MODE_MIN_DIP = 0.7
"""... and the valley to its neighbour peak is below this fraction of the lower peak [-]."""
MODE_FIT_TOL_M = 0.6
"""Lanes centred on the modes must fit them this well, else the width is split evenly [m]."""
MIN_RUN_CUTS = 3
"""A further lane must span at least this many consecutive cross-sections [-]."""


def reference_lane_width(strips) -> float:
    """The site's own lane width [m]: median of the median widths of polygons narrower than
    :data:`SPLIT_FACTOR` nominal lanes (at least 3 of them), else :data:`NOMINAL_LANE_WIDTH_M`."""
    single = [float(np.median(s.widths)) for s in strips
              if float(np.median(s.widths)) < SPLIT_FACTOR * NOMINAL_LANE_WIDTH_M]
    return float(np.median(single)) if len(single) >= 3 else NOMINAL_LANE_WIDTH_M


def lanes_for_width(width_m, lane_width_m: float) -> np.ndarray:
    """Lanes a cross-section of ``width_m`` holds: 1 below :data:`SPLIT_FACTOR` lane widths,
    then one more per further lane width (2 from 1.6, 3 from 2.6 lane widths …) [-]."""
    w = np.asarray(width_m, float) / lane_width_m
    return np.maximum(1, np.floor(w + (2.0 - SPLIT_FACTOR))).astype(int)


@dataclass
class LaneCountDecision:
    """How many SUMO lanes one polygon becomes, and why (a ``lane_count_decisions`` entry)."""

    polygon: int
    width_m: float                 # median width over the cross-sections
    lanes: int
    widths: list[float]            # median width of each lane, right to left [m]
    reason: str
    support: str                   # "width", "width and trajectories" or "trajectories"
    trajectories: dict | None = None
    fractions: list[float] | None = None  # lane borders across the wide part, right to left [-]

    def describe(self) -> dict:
        return {"polygon": self.polygon, "width_m": round(self.width_m, 3), "lanes": self.lanes,
                "widths": [round(w, 3) for w in self.widths], "reason": self.reason,
                "support": self.support, "trajectories": self.trajectories}


def lateral_modes(offsets_m: np.ndarray, width_m: float) -> list[float]:
    """Peaks (lateral positions [m] from the right border) of the distribution of per-vehicle
    lateral positions across a lane polygon of ``width_m``."""
    x = np.asarray(offsets_m, float)
    edges = np.arange(0.0, width_m + MODE_BIN_M, MODE_BIN_M)
    hist, _ = np.histogram(np.clip(x, 0.0, width_m - 1e-9), bins=edges)
    k = np.arange(-4 * MODE_SMOOTH_M, 4 * MODE_SMOOTH_M + 1e-9, MODE_BIN_M)
    kernel = np.exp(-0.5 * (k / MODE_SMOOTH_M) ** 2)
    dens = np.convolve(np.pad(hist.astype(float), len(k) // 2), kernel, mode="valid")
    centres = 0.5 * (edges[:-1] + edges[1:])
    top = float(dens.max()) if len(dens) else 0.0
    peaks = [i for i in range(len(dens))
             if dens[i] >= MODE_MIN_HEIGHT * top and dens[i] > 0
             and (i == 0 or dens[i] > dens[i - 1]) and (i == len(dens) - 1 or dens[i] >= dens[i + 1])]
    kept: list[int] = []
    for i in peaks:
        if kept and dens[kept[-1]:i + 1].min() > MODE_MIN_DIP * min(dens[kept[-1]], dens[i]):
            if dens[i] > dens[kept[-1]]:
                kept[-1] = i  # no real valley between them: one peak, the higher
            continue
        kept.append(i)
    return [float(centres[i]) for i in kept]


def lane_borders(centres_m: list[float], width_m: float) -> list[float] | None:
    """Lane borders (fractions of ``width_m``, right to left, 0 and 1 included) whose lanes are
    centred nearest (least squares) on ``centres_m`` [m from the right border]; None when they
    fit the centres worse than :data:`MODE_FIT_TOL_M` or would not increase."""
    n = len(centres_m)
    a = np.zeros((n, n - 1))
    rhs = np.asarray(centres_m, float).copy()
    for j in range(n):  # lane j centre = (b_j + b_j+1) / 2, b_0 = 0, b_n = width
        if j > 0:
            a[j, j - 1] = 0.5
        if j < n - 1:
            a[j, j] = 0.5
    rhs[-1] -= 0.5 * width_m
    inner = np.linalg.lstsq(a, rhs, rcond=None)[0]
    b = np.concatenate([[0.0], inner, [width_m]])
    misfit = np.abs(0.5 * (b[:-1] + b[1:]) - np.asarray(centres_m, float)).max()
    if misfit > MODE_FIT_TOL_M or not np.all(np.diff(b) > 0.05 * width_m):
        return None
    return [float(v) for v in b / width_m]


def decide_lane_count(strip, lane_width_m: float, offsets_m: np.ndarray | None = None,
                      tracks: int = 0, source: str | None = None, evidence: bool = True
                      ) -> LaneCountDecision:
    """Lanes of one measured polygon (``strip``, widths per cross-section) at a site whose lanes
    are ``lane_width_m`` wide. ``offsets_m``: per-vehicle lateral positions [m] from the right
    border over the polygon's wide part (``tracks`` vehicles, from ``source``); they decide
    together with the width when ``evidence`` (a real recording) and there are at least
    :data:`MIN_SUPPORT_TRACKS`, else they are only reported."""
    widths = np.asarray(strip.widths, float)
    median = float(np.median(widths))
    by_width = int(lanes_for_width(median, lane_width_m))
    rule = (f"median width {median:.2f} m = {median / lane_width_m:.2f} x the site's lane width "
            f"{lane_width_m:.2f} m (more than one lane from {SPLIT_FACTOR} lane widths)")
    seen = None
    modes: list[float] = []
    if offsets_m is not None and tracks:
        wide = widths[lanes_for_width(widths, lane_width_m) >= by_width]
        across = float(np.median(wide)) if len(wide) else median
        modes = lateral_modes(offsets_m, across)
        seen = {"source": source, "vehicles": int(tracks), "modes": len(modes),
                "mode_positions_m": [round(m, 2) for m in modes],
                "used": bool(evidence and tracks >= MIN_SUPPORT_TRACKS)}
        if not evidence:
            seen["why_not_used"] = ("the recording is SYNTHETIC (simulated on a net of this "
                                    "project): its lateral spread shows that net, not the road")
        elif tracks < MIN_SUPPORT_TRACKS:
            seen["why_not_used"] = f"fewer than {MIN_SUPPORT_TRACKS} vehicles in the polygon"
    lanes, support, fractions = by_width, "width", None
    if seen is not None and seen["used"] and modes:
        lanes = max(1, min(by_width, len(modes)))
        support = "width and trajectories" if lanes == by_width else "trajectories"
        if lanes == len(modes) and lanes > 1:
            across = float(np.median(widths[lanes_for_width(widths, lane_width_m) >= lanes]))
            fractions = lane_borders(modes, across)
        rule += f"; {len(modes)} lateral mode(s) in {tracks} vehicles"
    if fractions is None:
        fractions = list(np.linspace(0.0, 1.0, lanes + 1))
    lane_widths = [median * (b - a) for a, b in zip(fractions[:-1], fractions[1:], strict=True)]
    if lanes > 1:
        wide = widths[lanes_for_width(widths, lane_width_m) >= lanes]
        lane_widths = [float(np.median(wide)) * (b - a)
                       for a, b in zip(fractions[:-1], fractions[1:], strict=True)]
    reason = (f"{lanes} lane{'s' if lanes > 1 else ''}: {rule}"
              + ("" if lanes == 1 or support != "width" else "; split evenly (no lateral evidence)"))
    return LaneCountDecision(strip.index, median, lanes, [float(w) for w in lane_widths], reason,
                             support, seen, [float(f) for f in fractions])


def _longest_run(mask: np.ndarray) -> tuple[int, int]:
    """(start, stop) of the longest run of True in ``mask`` ((0, 0) when none)."""
    best, start = (0, 0), None
    for i, v in enumerate([*mask.tolist(), False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def split_strip(strip, decision: LaneCountDecision, direction: np.ndarray, lane_width_m: float):
    """The polygon ``strip`` as ``decision.lanes`` lane strips (right to left in the travel
    ``direction``), each with its own centre-line and widths. Lane ``j`` spans the longest run
    of cross-sections wide enough for ``j + 1`` lanes (:func:`lanes_for_width`); where fewer
    lanes fit, the lanes there share the width evenly, elsewhere by ``decision.fractions``.
    Lane 0 keeps the polygon's index, lane ``j`` gets ``index + j * SUB_LANE_STRIDE``."""
    if decision.lanes <= 1:
        return [strip]
    s = strip.oriented(direction)
    c, w = s.centre, s.widths
    tang = np.gradient(c, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    left = np.c_[-tang[:, 1], tang[:, 0]]
    right_border = c - 0.5 * w[:, None] * left
    fit = np.minimum(lanes_for_width(w, lane_width_m), decision.lanes)
    spans = []
    for j in range(decision.lanes):
        a, b = (0, len(w)) if j == 0 else _longest_run(fit > j)
        if b - a < MIN_RUN_CUTS:
            break
        spans.append((a, b))
    n_here = np.array([sum(a <= k < b for a, b in spans) for k in range(len(w))])
    frac = np.asarray(decision.fractions if decision.fractions and len(spans) == decision.lanes
                      else np.linspace(0, 1, len(spans) + 1))
    out = []
    for j, (a, b) in enumerate(spans):
        lo = np.where(n_here == len(spans), frac[j], j / np.maximum(n_here, 1))
        hi = np.where(n_here == len(spans), frac[j + 1], (j + 1) / np.maximum(n_here, 1))
        centre = right_border + (0.5 * (lo + hi) * w)[:, None] * left
        lane_w = (hi - lo) * w
        seg = slice(a, b)
        length = float(np.sum(np.linalg.norm(np.diff(centre[seg], axis=0), axis=1)))
        out.append(replace(s, index=s.index + j * SUB_LANE_STRIDE, centre=centre[seg].copy(),
                           widths=lane_w[seg].copy(), length=length if j else s.length,
                           sub_lane=j))
    return out
