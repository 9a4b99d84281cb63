"""Polygon meshing: constrained Delaunay triangulation (shapely 2) and extruded prisms.

``shapely.constrained_delaunay_triangles`` respects concave outlines and holes (plain
``delaunay_triangles`` would fill them), adds no Steiner points and runs on arrays of polygons, so
all junctions (or all building footprints) of a network are triangulated in one call.
"""

from __future__ import annotations

import numpy as np
import shapely

from citysim_twin.export.mesh import TriMesh, concat


def valid_polygons(rings: list, min_area: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Shapely polygons from outline rings [(n, 2) m], repaired with ``make_valid``.

    Returns (polygonal parts, index of the ring each part came from); slivers below
    ``min_area`` [m²] and non-polygonal leftovers are dropped.
    """
    geoms = []
    for ring in rings:
        ring = np.asarray(ring, float)[:, :2]
        geoms.append(shapely.Polygon(ring) if len(ring) >= 3 else shapely.Polygon())
    arr = shapely.make_valid(np.array(geoms, dtype=object))
    parts, owner = shapely.get_parts(arr, return_index=True)
    is_poly = shapely.get_type_id(parts) == 3  # Polygon
    parts, owner = parts[is_poly], owner[is_poly]
    big = shapely.area(parts) >= min_area
    return parts[big], owner[big]


def triangulate(polygons: np.ndarray, owner: np.ndarray, z: np.ndarray | float = 0.0) -> TriMesh:
    """Upward-facing triangles covering each polygon exactly (no holes filled, no overlaps).

    ``z`` [m]: one height, or an array indexed by owner. Vertices are shared within a polygon;
    UVs are planar (x, y) in metres.
    """
    if len(polygons) == 0:
        return TriMesh.empty()
    tri_sets = shapely.constrained_delaunay_triangles(polygons)
    tris_geom, tri_src = shapely.get_parts(tri_sets, return_index=True)
    if len(tris_geom) == 0:
        return TriMesh.empty()
    rings = shapely.get_exterior_ring(tris_geom)
    coords = shapely.get_coordinates(rings).reshape(-1, 4, 2)[:, :3, :]  # drop the closing point
    corners = coords.reshape(-1, 2)
    tri_owner = np.asarray(owner)[tri_src]
    # share vertices within one owner polygon: unique on (owner, x, y)
    key = np.column_stack([np.repeat(tri_owner, 3).astype(np.float64), np.round(corners, 6)])
    uniq, inverse = np.unique(key, axis=0, return_inverse=True)
    tris = inverse.reshape(-1, 3).astype(np.int64)
    pts = np.zeros((len(uniq), 3))
    pts[:, :2] = uniq[:, 1:]
    pts[:, 2] = np.asarray(z, float)[uniq[:, 0].astype(np.int64)] if np.ndim(z) else float(z)
    mesh = TriMesh(pts, tris, pts[:, :2].copy(), tri_owner.astype(np.int64))
    # counter-clockwise seen from above (+z normal)
    flip = mesh.face_normals()[:, 2] < 0
    tris[flip] = tris[flip][:, [0, 2, 1]]
    return mesh.without_degenerate()


def prisms(
    polygons: np.ndarray, owner: np.ndarray, base: np.ndarray, height: np.ndarray
) -> tuple[TriMesh, TriMesh]:
    """Extruded footprints: (roofs, walls). ``base``/``height`` [m] per owner index.

    Roofs are the triangulated footprints at ``base + height``; walls are one quad (two faces) per
    outline edge with their own vertices (UV s = metres along the outline, t = metres up).
    """
    base = np.asarray(base, float)
    height = np.asarray(height, float)
    roofs = triangulate(polygons, owner, base + height)
    walls = []
    for rings_fn in (shapely.get_exterior_ring,):
        rings = rings_fn(polygons)
        walls.append(_ring_walls(rings, owner, base, height, outward_ccw=True))
    n_int = shapely.get_num_interior_rings(polygons)
    if n_int.sum():
        holes, hole_src = shapely.get_parts(
            shapely.get_interior_ring(np.repeat(polygons, n_int), _interior_index(n_int)),
            return_index=True,
        )
        hole_owner = np.repeat(owner, n_int)[hole_src]
        walls.append(_ring_walls(holes, hole_owner, base, height, outward_ccw=False))
    return roofs, concat(walls)


def _interior_index(n_int: np.ndarray) -> np.ndarray:
    return np.arange(int(n_int.sum())) - np.repeat(np.cumsum(n_int) - n_int, n_int)


def _ring_walls(rings, owner, base, height, *, outward_ccw: bool) -> TriMesh:
    """Quads along closed rings; normals point away from the polygon interior."""
    if len(rings) == 0:
        return TriMesh.empty()
    # orient exterior rings counter-clockwise, holes clockwise, then walls face right of travel
    rings = shapely.force_2d(rings)
    coords, ring_idx = shapely.get_coordinates(rings, return_index=True)
    ccw = shapely.is_ccw(rings)
    want = np.full(len(rings), outward_ccw)
    counts = np.bincount(ring_idx, minlength=len(rings))
    starts = np.concatenate([[0], np.cumsum(counts)])
    a_list = []
    for i in range(len(rings)):
        c = coords[starts[i] : starts[i + 1]]
        if ccw[i] != want[i]:
            c = c[::-1]
        a_list.append(c)
    c = np.concatenate(a_list) if a_list else np.zeros((0, 2))
    own_pt = np.repeat(np.arange(len(rings)), counts)
    nxt = np.ones(len(c), bool)
    nxt[starts[1:] - 1] = False  # last point repeats the first: no edge from it
    k = np.flatnonzero(nxt)
    p0, p1 = c[k], c[k + 1]
    seg_len = np.linalg.norm(p1 - p0, axis=1)
    ok = seg_len > 1e-4
    k, p0, p1, seg_len = k[ok], p0[ok], p1[ok], seg_len[ok]
    o = np.asarray(owner)[own_pt[k]]
    z0 = base[o]
    z1 = base[o] + height[o]
    m = len(k)
    pts = np.empty((4 * m, 3))
    pts[0::4, :2], pts[0::4, 2] = p0, z0
    pts[1::4, :2], pts[1::4, 2] = p1, z0
    pts[2::4, :2], pts[2::4, 2] = p1, z1
    pts[3::4, :2], pts[3::4, 2] = p0, z1
    s_along = np.zeros(m)
    st = np.empty((4 * m, 2))
    st[0::4] = np.column_stack([s_along, np.zeros(m)])
    st[1::4] = np.column_stack([s_along + seg_len, np.zeros(m)])
    st[2::4] = np.column_stack([s_along + seg_len, height[o]])
    st[3::4] = np.column_stack([s_along, height[o]])
    b = 4 * np.arange(m)
    # ring counter-clockwise: outside is to the right of travel; (p0, p1, top1) faces outward
    tris = np.empty((2 * m, 3), np.int64)
    tris[0::2] = np.stack([b, b + 1, b + 2], 1)
    tris[1::2] = np.stack([b, b + 2, b + 3], 1)
    return TriMesh(pts, tris, st, np.repeat(o, 2)).without_degenerate()
