"""The export's scene: every mesh, prop and material, built from a network (+ OSM buildings).

Engine-neutral (numpy only): :mod:`citysim_twin.export.usd_stage` writes it as USD and
:mod:`citysim_twin.export.formats` as glTF. Everything is in the local frame
(:mod:`citysim_twin.export.frame`), z up, metres. Heights above the road surface [m]:
markings/stop lines/crosswalk bars :data:`MARKING_Z`, sidewalks :data:`CURB_HEIGHT`, ground
plane :data:`GROUND_Z`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import shapely

from citysim_twin.export import polygons as poly
from citysim_twin.export import strips
from citysim_twin.export.mesh import TriMesh, concat, split_by_owner
from citysim_twin.export.netgeom import NetGeometry
from citysim_twin.export.strips import Polylines

log = logging.getLogger(__name__)

MARKING_Z = 0.02
MARKING_HALF_WIDTH = 0.075
MARKING_INSET = 0.15
DASH_M, GAP_M = 3.0, 9.0  # US lane line: 10 ft dash, 30 ft gap
STOP_LINE_M = (0.1, 0.6)  # from/to this far before the lane end [m]
ZEBRA_BAR_M, ZEBRA_GAP_M = 0.6, 0.6
CURB_HEIGHT = 0.15
GROUND_Z = -0.05
GROUND_MARGIN_M = 30.0
POLE_OFFSET_M = 1.0
ARM_HEIGHT_M = 5.8
HEAD_HEIGHT_M = 5.2

MATERIALS: dict[str, tuple[tuple[float, float, float], float]] = {
    # name: (diffuse colour (linear RGB), roughness)
    "asphalt": ((0.05, 0.05, 0.055), 0.9),
    "junction_asphalt": ((0.06, 0.06, 0.065), 0.9),
    "bike_lane": ((0.35, 0.08, 0.06), 0.85),
    "rail_bed": ((0.25, 0.22, 0.2), 0.95),
    "concrete": ((0.45, 0.45, 0.43), 0.8),
    "paint_white": ((0.85, 0.85, 0.85), 0.6),
    "paint_yellow": ((0.8, 0.6, 0.05), 0.6),
    "building": ((0.55, 0.5, 0.45), 0.85),
    "roof": ((0.3, 0.28, 0.27), 0.9),
    "grass": ((0.12, 0.22, 0.08), 1.0),
    "signal_metal": ((0.08, 0.08, 0.08), 0.5),
    "signal_head": ((0.1, 0.1, 0.02), 0.4),
}
LANE_MATERIAL = {"road": "asphalt", "sidewalk": "concrete", "bike": "bike_lane", "rail": "rail_bed"}
LANE_SEMANTIC = {"road": "road", "sidewalk": "sidewalk", "bike": "bike_lane", "rail": "rail_track"}


@dataclass
class Part:
    """One mesh prim: ``group`` (parent scope), ``sid`` (source id, escaped into the prim name),
    material, semantic class, extra attributes (``sumo:*`` / ``osm:*``) and the tile it is in."""

    group: str
    sid: str
    mesh: TriMesh
    material: str
    semantic: str
    attrs: dict[str, object] = field(default_factory=dict)
    tile: tuple[int, int] = (0, 0)


@dataclass
class Props:
    """Instanced signal hardware: prototype names, and per instance prototype index,
    position (n, 3) [m], yaw [rad, CCW from +x], scale (n, 3), and the SUMO junction id."""

    prototypes: tuple[str, ...] = ("Pole", "MastArm", "SignalHead")
    proto_index: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int32))
    position: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    scale: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    junction: list[str] = field(default_factory=list)

    @property
    def count(self) -> int:
        return len(self.proto_index)


@dataclass
class Scene:
    parts: list[Part]
    props: Props
    bounds: tuple[float, float, float, float]
    stats: dict[str, int] = field(default_factory=dict)

    @property
    def triangles(self) -> int:
        return int(sum(p.mesh.n_faces for p in self.parts))

    def untiled(self) -> Scene:
        """The same scene with the per-tile pieces of merged parts joined into one part each."""
        merged: dict[tuple[str, str], list[Part]] = {}
        for p in self.parts:
            merged.setdefault((p.group, p.sid), []).append(p)
        parts = []
        for pieces in merged.values():
            first = pieces[0]
            mesh = first.mesh if len(pieces) == 1 else concat([p.mesh for p in pieces])
            parts.append(Part(first.group, first.sid, mesh, first.material, first.semantic,
                              first.attrs, (0, 0)))
        return Scene(parts, self.props, self.bounds, self.stats)


def build_scene(
    geom: NetGeometry,
    buildings_local: list | None = None,
    *,
    tile_size: float | None = None,
) -> Scene:
    """All parts of the base map. ``buildings_local``: [(osm_id, outer (n,2), holes, height,
    base, kind)] in local metres. ``tile_size`` [m] assigns parts to square tiles (None: one)."""

    def tile_of(xy: np.ndarray) -> np.ndarray:
        if not tile_size:
            return np.zeros((len(xy), 2), np.int64)
        return np.floor(np.asarray(xy)[:, :2] / tile_size).astype(np.int64)

    parts: list[Part] = []
    lanes, kept = geom.lanes.cleaned()
    lane_pts_tile = tile_of(lanes.points[lanes.starts[:-1]]) if lanes.count else np.zeros((0, 2))
    kinds = geom.lane_kind[kept]
    width = geom.lane_width[kept]
    lane_tile = {int(k): tuple(lane_pts_tile[i]) for i, k in enumerate(kept)}

    # ---- lane surfaces (sidewalks raised, with curb faces) --------------------------------
    z_lift = np.where(kinds == "sidewalk", CURB_HEIGHT, 0.0)
    lifted = Polylines(lanes.points.copy(), lanes.starts)
    lifted.points[:, 2] += z_lift[lanes.owner()]
    surf = strips.strip_mesh(lifted, width / 2.0)
    for i, m in split_by_owner(surf).items():
        k = int(kept[i])
        parts.append(Part(
            "Lanes", geom.lane_ids[k], m, LANE_MATERIAL[kinds[i]], LANE_SEMANTIC[kinds[i]],
            {"sumo:id": geom.lane_ids[k], "sumo:edge": geom.lane_edge[k],
             "sumo:laneIndex": int(geom.lane_index[k]), "sumo:width": float(geom.lane_width[k]),
             "sumo:allow": geom.lane_perm[k]},
            lane_tile[k],
        ))
    side = np.flatnonzero(kinds == "sidewalk")
    if len(side):
        sl = strips.take(lanes, np.concatenate([side, side]))
        lat = np.concatenate([width[side] / 2, -width[side] / 2])
        walls = strips.wall_mesh(
            sl, lat, CURB_HEIGHT, outward_left=np.r_[np.ones(len(side), bool), np.zeros(len(side), bool)]
        )
        walls = TriMesh(walls.points, walls.tris, walls.st, np.concatenate([side, side])[walls.face_owner])
        parts += _merged_by_tile(walls, kept, lane_tile, "Curbs", "curbs", "concrete", "curb")

    # ---- junction areas: constrained Delaunay, no holes, no overlaps ----------------------
    jpoly, jown = poly.valid_polygons(geom.junction_rings)
    jmesh = poly.triangulate(jpoly, jown, geom.junction_z)
    j_tile = (tile_of(np.array([r.mean(axis=0) for r in geom.junction_rings])) if geom.junction_rings
              else np.zeros((0, 2), np.int64))
    for j, m in split_by_owner(jmesh).items():
        parts.append(Part(
            "Junctions", geom.junction_ids[j], m, "junction_asphalt", "junction",
            {"sumo:id": geom.junction_ids[j], "sumo:type": geom.junction_type[j]}, tuple(j_tile[j]),
        ))

    # ---- lane markings -------------------------------------------------------------------
    solid_w, solid_y, dashed = _marking_specs(geom, kept, kinds)
    for (idx, lat), material in ((solid_w, "paint_white"), (solid_y, "paint_yellow")):
        m = strips.strip_mesh(strips.take(lanes, idx), MARKING_HALF_WIDTH, lat, z_offset=MARKING_Z)
        m = TriMesh(m.points, m.tris, m.st, idx[m.face_owner])
        name = "solid_white" if material == "paint_white" else "solid_yellow"
        parts += _merged_by_tile(m, kept, lane_tile, "Markings", name, material, "lane_marking")
    idx, lat = dashed
    m = strips.dashed_strip_mesh(
        strips.take(lanes, idx), MARKING_HALF_WIDTH, lat, dash=DASH_M, gap=GAP_M, z_offset=MARKING_Z
    )
    m = TriMesh(m.points, m.tris, m.st, idx[m.face_owner])
    parts += _merged_by_tile(m, kept, lane_tile, "Markings", "dashed_white", "paint_white", "lane_marking")

    # ---- stop lines and signal hardware at traffic lights ---------------------------------
    at_tls = np.flatnonzero(geom.lane_tls[kept] & (kinds == "road"))
    props = Props()
    if len(at_tls):
        tl = strips.take(lanes, at_tls)
        length = tl.lengths()
        stop = tl.sub_range(length - STOP_LINE_M[1], length - STOP_LINE_M[0])
        m = strips.strip_mesh(stop, width[at_tls] / 2 - 0.05, z_offset=MARKING_Z)
        m = TriMesh(m.points, m.tris, m.st, at_tls[m.face_owner])
        parts += _merged_by_tile(m, kept, lane_tile, "Markings", "stop_lines", "paint_white", "stop_line")
        props = _signal_props(geom, lanes, kept, at_tls, width)

    # ---- crosswalks ----------------------------------------------------------------------
    cw, c_kept = geom.crossings.cleaned()
    if cw.count:
        m = strips.dashed_strip_mesh(
            cw, geom.crossing_width[c_kept] / 2, dash=ZEBRA_BAR_M, gap=ZEBRA_GAP_M, z_offset=MARKING_Z
        )
        c_tile = tile_of(cw.points[cw.starts[:-1]])
        ids = {"sumo:ids": [geom.crossing_ids[c] for c in c_kept]}
        parts += _split_by_tile(m, c_tile[m.face_owner], "Crosswalks", "crosswalks", "paint_white",
                                "crosswalk", ids)

    # ---- buildings -----------------------------------------------------------------------
    if buildings_local:
        parts += _building_parts(buildings_local, tile_of)

    # ---- ground plane --------------------------------------------------------------------
    xmin, ymin, xmax, ymax = _scene_bounds(parts, geom.bounds)
    g = GROUND_MARGIN_M
    gp = np.array([[xmin - g, ymin - g, GROUND_Z], [xmax + g, ymin - g, GROUND_Z],
                   [xmax + g, ymax + g, GROUND_Z], [xmin - g, ymax + g, GROUND_Z]])
    ground = TriMesh(gp, np.array([[0, 1, 2], [0, 2, 3]]), gp[:, :2] - gp[0, :2], np.zeros(2, np.int64))
    parts.append(Part("Ground", "ground", ground, "grass", "ground", {}, (0, 0)))
    stats = {
        "lanes": int(len(kept)), "junctions": len(geom.junction_ids),
        "crossings": int(cw.count), "signal_instances": props.count,
        "buildings": len(buildings_local or []),
    }
    return Scene(parts, props, (xmin, ymin, xmax, ymax), stats)


def _merged_by_tile(mesh, kept, lane_tile, group, name, material, semantic) -> list[Part]:
    """One merged part per tile from faces owned by (cleaned) lane indices."""
    if mesh.n_faces == 0:
        return []
    tiles = np.array([lane_tile[int(k)] for k in kept], np.int64).reshape(-1, 2)
    return _split_by_tile(mesh, tiles[mesh.face_owner], group, name, material, semantic, {})


def _split_by_tile(mesh, face_tile, group, name, material, semantic, attrs) -> list[Part]:
    keys, key_of_face = np.unique(face_tile, axis=0, return_inverse=True)
    pieces = split_by_owner(
        TriMesh(mesh.points, mesh.tris, mesh.st, key_of_face.ravel().astype(np.int64))
    ) if len(keys) > 1 else {0: mesh}
    return [
        Part(group, name, piece, material, semantic, attrs, (int(keys[k][0]), int(keys[k][1])))
        for k, piece in pieces.items()
    ]


def _marking_specs(geom: NetGeometry, kept: np.ndarray, kinds: np.ndarray
                   ) -> tuple[tuple[np.ndarray, np.ndarray], ...]:
    """(solid white, solid yellow, dashed white) line specs as (cleaned lane index, lateral [m]).

    Per edge over its vehicle lanes (right to left): right edge line solid white; between two
    lanes dashed when their permissions match and cars may change lanes both ways (SUMO
    ``changeLeft``/``changeRight``), solid otherwise; left edge line solid yellow
    (two opposite edges side by side give a double yellow centre line).
    """
    by_edge: dict[str, list[int]] = {}
    for i, k in enumerate(kept):
        if kinds[i] in ("road", "bike"):
            by_edge.setdefault(geom.lane_edge[k], []).append(i)
    # (lane indices, lateral offsets [m]) of each line kind
    sw: tuple[list[int], list[float]] = ([], [])
    sy: tuple[list[int], list[float]] = ([], [])
    da: tuple[list[int], list[float]] = ([], [])
    for lanes in by_edge.values():
        lanes.sort(key=lambda i: geom.lane_index[kept[i]])
        if all(kinds[i] == "bike" for i in lanes):
            continue
        w = [geom.lane_width[kept[i]] / 2 for i in lanes]
        sw[0].append(lanes[0])
        sw[1].append(-(w[0] - MARKING_INSET))
        sy[0].append(lanes[-1])
        sy[1].append(w[-1] - MARKING_INSET)
        for a, b, wa in zip(lanes[:-1], lanes[1:], w[:-1]):
            same = geom.lane_perm[kept[a]] == geom.lane_perm[kept[b]]
            may_change = geom.lane_change[kept[a], 0] and geom.lane_change[kept[b], 1]
            target = da if same and may_change else sw
            target[0].append(a)
            target[1].append(wa)
    return tuple((np.asarray(i, np.int64), np.asarray(lat, float)) for i, lat in (sw, sy, da))


def _signal_props(geom, lanes, kept, at_tls, width) -> Props:
    """A pole at the right curb of every signalised approach (edge), a mast arm over its lanes
    and a signal head above each lane end facing the approaching traffic."""
    edge_of = np.array([geom.lane_edge[kept[i]] for i in at_tls], dtype=object)
    order = np.lexsort((geom.lane_index[kept[at_tls]], edge_of))
    lane_sel = at_tls[order]
    end, d = strips.end_frames(strips.take(lanes, lane_sel))
    edges = edge_of[order]
    first = np.flatnonzero(np.r_[True, edges[1:] != edges[:-1]])
    w = width[lane_sel]
    span = np.add.reduceat(w, first) + POLE_OFFSET_M
    dr = d[first]
    right = np.column_stack([dr[:, 1], -dr[:, 0]])  # right-hand normal of each approach
    off = (w[first] / 2 + POLE_OFFSET_M)[:, None]
    base = end[first].copy()
    base[:, :2] += right * off
    n_app, n_heads = len(first), len(lane_sel)
    proto = np.concatenate([np.zeros(n_app), np.ones(n_app), np.full(n_heads, 2)]).astype(np.int32)
    pos = np.concatenate([base, base + (0, 0, ARM_HEIGHT_M), end + (0, 0, HEAD_HEIGHT_M)])
    yaw = np.concatenate([
        np.arctan2(dr[:, 1], dr[:, 0]), np.arctan2(-right[:, 1], -right[:, 0]),
        np.arctan2(-d[:, 1], -d[:, 0]),
    ])
    scale = np.ones((len(proto), 3))
    scale[n_app:2 * n_app, 0] = span
    to_node = [geom.lane_edge_to[kept[i]] for i in lane_sel]
    junction = [to_node[i] for i in first] * 2 + to_node
    return Props(proto_index=proto, position=pos, yaw=yaw, scale=scale, junction=junction)


def _building_parts(buildings_local, tile_of) -> list[Part]:
    rings, holes, heights, bases = [], [], [], []
    for _, outer, hs, h, b, _kind in buildings_local:
        rings.append(outer)
        holes.append(hs)
        heights.append(h)
        bases.append(b)
    geoms = [shapely.Polygon(o, hs) for o, hs in zip(rings, holes)]
    valid = shapely.make_valid(np.array(geoms, dtype=object))
    parts_g, owner = shapely.get_parts(valid, return_index=True)
    ok = (shapely.get_type_id(parts_g) == 3) & (shapely.area(parts_g) > 0.5)
    parts_g, owner = parts_g[ok], owner[ok]
    roofs, walls = poly.prisms(parts_g, owner, np.asarray(bases), np.asarray(heights))
    roof_parts = split_by_owner(roofs)
    wall_parts = split_by_owner(walls)
    centre = tile_of(np.array([np.mean(np.asarray(o), axis=0) for o in rings]))
    out = []
    for b in sorted(set(roof_parts) | set(wall_parts)):
        osm_id, _, _, h, base, kind = buildings_local[b]
        pieces = [m for m in (wall_parts.get(b), roof_parts.get(b)) if m is not None]
        mesh = concat(pieces)
        out.append(Part("Buildings", osm_id, mesh, "building", "building",
                        {"osm:id": osm_id, "osm:building": kind, "height_m": float(h)}, tuple(centre[b])))
    return out


def _scene_bounds(parts: list[Part], fallback) -> tuple[float, float, float, float]:
    pts = [p.mesh.points[:, :2] for p in parts if len(p.mesh.points)]
    if not pts:
        xmin, ymin, xmax, ymax = (float(v) for v in fallback)
        return xmin, ymin, xmax, ymax
    allp = np.concatenate(pts)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])
