"""Vectorised triangle strips along many polylines at once (lanes, markings, crosswalk bars).

All polylines are packed into one point array with ``starts`` offsets (CSR layout), so offsetting,
mitring, dashing and triangulating run as numpy operations over every lane of a network together;
no Python loop per lane or per vertex. Units are metres in the export's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from citysim_twin.export.mesh import TriMesh, concat
from citysim_twin.export.polygons import triangulate

MITER_LIMIT = 3.0
"""largest mitre stretch (1/cos of half the turning angle) before the offset is clamped"""


@dataclass(frozen=True)
class Polylines:
    """Many polylines packed together: ``points`` (N, 3) [m]; polyline i is
    ``points[starts[i]:starts[i+1]]``."""

    points: np.ndarray
    starts: np.ndarray

    @property
    def count(self) -> int:
        return len(self.starts) - 1

    @classmethod
    def from_list(cls, shapes: list) -> Polylines:
        """Pack a list of (n_i, 2|3) sequences (z = 0 when 2D)."""
        arrays = [np.asarray(s, np.float64).reshape(-1, np.shape(s)[-1] if len(s) else 2) for s in shapes]
        lengths = np.array([len(a) for a in arrays], np.int64)
        starts = np.zeros(len(arrays) + 1, np.int64)
        np.cumsum(lengths, out=starts[1:])
        pts = np.zeros((int(starts[-1]), 3))
        for a, s in zip(arrays, starts[:-1]):
            pts[s : s + len(a), : a.shape[1]] = a[:, :3]
        return cls(pts, starts)

    def owner(self) -> np.ndarray:
        """Polyline index of every point."""
        return np.repeat(np.arange(self.count), np.diff(self.starts))

    def cleaned(self, eps: float = 1e-4) -> tuple[Polylines, np.ndarray]:
        """Drop consecutive duplicate points and polylines left with < 2 points.

        Returns the cleaned polylines and the indices (into ``self``) of the polylines kept.
        """
        own = self.owner()
        keep = np.ones(len(self.points), bool)
        if len(self.points) > 1:
            step = np.linalg.norm(np.diff(self.points[:, :2], axis=0), axis=1)
            same_line = own[1:] == own[:-1]
            keep[1:] = ~(same_line & (step < eps))
        counts = np.bincount(own[keep], minlength=self.count)
        kept_lines = np.flatnonzero(counts >= 2)
        keep &= np.isin(own, kept_lines)
        new_starts = np.zeros(len(kept_lines) + 1, np.int64)
        np.cumsum(counts[kept_lines], out=new_starts[1:])
        return Polylines(self.points[keep], new_starts), kept_lines

    def arc_length(self) -> np.ndarray:
        """Cumulative 2D arc length [m] of every point from its polyline's start."""
        seg = np.zeros(len(self.points))
        if len(self.points) > 1:
            seg[1:] = np.linalg.norm(np.diff(self.points[:, :2], axis=0), axis=1)
        seg[self.starts[:-1]] = 0.0
        total = np.cumsum(seg)
        return total - np.repeat(total[self.starts[:-1]], np.diff(self.starts))

    def lengths(self) -> np.ndarray:
        s = self.arc_length()
        return s[self.starts[1:] - 1]

    def refined(self, breaks: np.ndarray, break_owner: np.ndarray) -> Polylines:
        """Insert points at arc lengths ``breaks`` [m] of polylines ``break_owner``."""
        s = self.arc_length()
        own = self.owner()
        span = self.lengths().max(initial=0.0) + 10.0
        g_old = s + own * span  # monotonic global parameter: one span per polyline
        g_new = np.asarray(breaks, float) + np.asarray(break_owner) * span
        g_all = np.concatenate([g_old, g_new])
        owners = np.concatenate([own, break_owner])
        order = np.lexsort((g_all, owners))
        g_all, owners = g_all[order], owners[order]
        uniq = np.ones(len(g_all), bool)
        uniq[1:] = (np.diff(g_all) > 1e-6) | (owners[1:] != owners[:-1])
        g_all, owners = g_all[uniq], owners[uniq]
        pts = np.stack([np.interp(g_all, g_old, self.points[:, k]) for k in range(3)], axis=1)
        starts = np.zeros(self.count + 1, np.int64)
        np.cumsum(np.bincount(owners, minlength=self.count), out=starts[1:])
        return Polylines(pts, starts)

    def sub_range(self, s0: np.ndarray, s1: np.ndarray) -> Polylines:
        """The piece between arc lengths s0 and s1 [m] of each polyline (clipped to it)."""
        length = self.lengths()
        s0 = np.clip(s0, 0.0, length)
        s1 = np.clip(s1, 0.0, length)
        idx = np.arange(self.count)
        ref = self.refined(np.concatenate([s0, s1]), np.concatenate([idx, idx]))
        s = ref.arc_length()
        own = ref.owner()
        keep = (s >= s0[own] - 1e-6) & (s <= s1[own] + 1e-6)
        counts = np.bincount(own[keep], minlength=self.count)
        starts = np.zeros(self.count + 1, np.int64)
        np.cumsum(counts, out=starts[1:])
        return Polylines(ref.points[keep], starts)


def vertex_normals_2d(lines: Polylines) -> np.ndarray:
    """Left-pointing mitred offset direction at every point (N, 2): unit normal × mitre stretch."""
    p = lines.points[:, :2]
    d = np.zeros((len(p), 2))
    d[:-1] = p[1:] - p[:-1]
    last = lines.starts[1:] - 1
    d[last] = 0.0  # no segment from a polyline's last point into the next polyline
    seg_len = np.linalg.norm(d, axis=1, keepdims=True)
    u = d / np.where(seg_len > 0, seg_len, 1.0)
    nrm_seg = np.stack([-u[:, 1], u[:, 0]], axis=1)  # normal of the segment starting at each point
    prev = np.zeros_like(nrm_seg)
    prev[1:] = nrm_seg[:-1]
    first = lines.starts[:-1]
    prev[first] = nrm_seg[first]  # first point: only the outgoing segment
    nxt = nrm_seg.copy()
    nxt[last] = prev[last]  # last point: only the incoming segment
    avg = prev + nxt
    norm = np.linalg.norm(avg, axis=1, keepdims=True)
    avg = np.where(norm > 1e-9, avg / np.where(norm > 0, norm, 1.0), nxt)
    cos_half = np.sum(avg * nxt, axis=1, keepdims=True)
    stretch = 1.0 / np.clip(cos_half, 1.0 / MITER_LIMIT, 1.0)
    return avg * stretch


def strip_mesh(
    lines: Polylines,
    half_width: np.ndarray | float,
    lateral: np.ndarray | float = 0.0,
    *,
    keep_segment: np.ndarray | None = None,
    z_offset: float = 0.0,
) -> TriMesh:
    """A strip of ``half_width`` [m] either side of each polyline shifted ``lateral`` [m] left.

    Vertex 2k is the right edge, 2k+1 the left edge at point k. Faces point up (+z).
    UVs: s = metres across from the right edge, t = arc length [m]. ``keep_segment`` (bool per
    point: the segment starting there) drops segments, which makes dashes.
    """
    n = len(lines.points)
    if n == 0 or lines.count == 0:
        return TriMesh.empty()
    own = lines.owner()
    hw = np.broadcast_to(np.asarray(half_width, float), (lines.count,))[own]
    lat = np.broadcast_to(np.asarray(lateral, float), (lines.count,))[own]
    off = vertex_normals_2d(lines)
    pts = np.empty((2 * n, 3))
    pts[0::2, :2] = lines.points[:, :2] + off * (lat - hw)[:, None]
    pts[1::2, :2] = lines.points[:, :2] + off * (lat + hw)[:, None]
    pts[0::2, 2] = pts[1::2, 2] = lines.points[:, 2] + z_offset
    s = lines.arc_length()
    st = np.empty((2 * n, 2))
    st[0::2, 0] = 0.0
    st[1::2, 0] = 2.0 * hw
    st[0::2, 1] = st[1::2, 1] = s
    seg = np.ones(n, bool)
    seg[lines.starts[1:] - 1] = False
    if keep_segment is not None:
        seg &= keep_segment
    k = np.flatnonzero(seg)
    r0, l0, r1, l1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
    tris = np.empty((2 * len(k), 3), np.int64)
    tris[0::2] = np.stack([r0, r1, l1], axis=1)
    tris[1::2] = np.stack([r0, l1, l0], axis=1)
    face_owner = np.repeat(own[k], 2)
    mesh = TriMesh(pts, tris, st, face_owner)
    up = mesh.face_normals()[:, 2] > 0
    if up.all():
        return mesh.compacted().without_degenerate()
    # A bend tighter than the half-width folds the inner edge back and turns faces over. Dashes
    # just lose those faces; whole strips of the (few) polylines concerned are re-meshed exactly
    # from their buffer polygon instead.
    if keep_segment is not None:
        return mesh.select_faces(up).without_degenerate()
    folded = np.unique(face_owner[~up])
    rest = mesh.select_faces(~np.isin(face_owner, folded)).without_degenerate()
    exact = _buffer_strips(lines, folded, hw[lines.starts[folded]], lat[lines.starts[folded]], z_offset)
    return concat([rest, exact])


def _buffer_strips(lines: Polylines, idx, half_width, lateral, z_offset: float) -> TriMesh:
    """Strips of polylines ``idx`` as constrained triangulations of their shapely buffers
    (flat caps, mitred like :func:`vertex_normals_2d`); UVs as in :func:`strip_mesh`."""
    meshes = []
    for i, hw, lat in zip(idx, half_width, lateral):
        p = lines.points[lines.starts[i] : lines.starts[i + 1]]
        centre = shapely.LineString(p[:, :2])
        axis = centre if lat == 0 else shapely.offset_curve(
            centre, lat, join_style="mitre", mitre_limit=MITER_LIMIT)
        area = shapely.make_valid(shapely.buffer(
            axis, hw, cap_style="flat", join_style="mitre", mitre_limit=MITER_LIMIT))
        parts = [g for g in shapely.get_parts(area) if g.geom_type == "Polygon" and g.area > 1e-6]
        if not parts:
            continue
        m = triangulate(np.array(parts, dtype=object), np.zeros(len(parts), np.int64))
        xy = m.points[:, :2]
        s_along = shapely.line_locate_point(centre, shapely.points(xy))
        ahead = shapely.get_coordinates(shapely.line_interpolate_point(centre, s_along + 0.01))
        back = shapely.get_coordinates(shapely.line_interpolate_point(centre, s_along - 0.01))
        foot = shapely.get_coordinates(shapely.line_interpolate_point(centre, s_along))
        d = ahead - back
        side = np.sign(d[:, 0] * (xy[:, 1] - foot[:, 1]) - d[:, 1] * (xy[:, 0] - foot[:, 0]))
        offset = side * np.hypot(*(xy - foot).T) - lat  # signed metres left of the strip axis
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
        pts = np.column_stack([xy, np.interp(s_along, arc, p[:, 2]) + z_offset])
        st = np.column_stack([np.clip(offset + hw, 0.0, 2 * hw), s_along])
        meshes.append(TriMesh(pts, m.tris, st, np.full(m.n_faces, i, np.int64)))
    return concat(meshes).without_degenerate() if meshes else TriMesh.empty()


def dashed_strip_mesh(
    lines: Polylines,
    half_width: np.ndarray | float,
    lateral: np.ndarray | float = 0.0,
    *,
    dash: float,
    gap: float,
    z_offset: float = 0.0,
) -> TriMesh:
    """Like :func:`strip_mesh` but only ``dash`` [m] out of every ``dash + gap`` [m] is kept."""
    if lines.count == 0:
        return TriMesh.empty()
    period = dash + gap
    length = lines.lengths()
    n_per = np.floor(length / period).astype(np.int64) + 1
    owner = np.repeat(np.arange(lines.count), n_per)
    k = np.arange(len(owner)) - np.repeat(np.cumsum(n_per) - n_per, n_per)
    breaks = np.concatenate([k * period, k * period + dash])
    owners = np.concatenate([owner, owner])
    inside = breaks <= length[owners]
    ref = lines.refined(breaks[inside], owners[inside])
    s = ref.arc_length()
    s_next = np.empty_like(s)
    s_next[:-1] = s[1:]
    s_next[-1] = s[-1]
    mid = 0.5 * (s + s_next)
    keep = np.mod(mid, period) < dash
    return strip_mesh(ref, half_width, lateral, keep_segment=keep, z_offset=z_offset)


def wall_mesh(lines: Polylines, lateral: np.ndarray, height: float, *, outward_left: np.ndarray) -> TriMesh:
    """Vertical walls (curb faces) of ``height`` [m] along each polyline shifted ``lateral`` [m].

    ``outward_left`` (bool per polyline) says whether the wall faces the polyline's left side.
    """
    n = len(lines.points)
    if n == 0:
        return TriMesh.empty()
    own = lines.owner()
    off = vertex_normals_2d(lines)
    base = lines.points[:, :2] + off * np.asarray(lateral, float)[own][:, None]
    pts = np.empty((2 * n, 3))
    pts[0::2, :2] = pts[1::2, :2] = base
    pts[0::2, 2] = lines.points[:, 2]
    pts[1::2, 2] = lines.points[:, 2] + height
    s = lines.arc_length()
    st = np.empty((2 * n, 2))
    st[0::2, 0], st[1::2, 0] = 0.0, height
    st[0::2, 1] = st[1::2, 1] = s
    seg = np.ones(n, bool)
    seg[lines.starts[1:] - 1] = False
    k = np.flatnonzero(seg)
    b0, t0, b1, t1 = 2 * k, 2 * k + 1, 2 * k + 2, 2 * k + 3
    left = outward_left[own[k]]
    # facing left: (b0, t0, t1) gives a normal to the left of the direction of travel
    tri_a = np.where(left[:, None], np.stack([b0, t0, t1], 1), np.stack([b0, t1, t0], 1))
    tri_b = np.where(left[:, None], np.stack([b0, t1, b1], 1), np.stack([b0, b1, t1], 1))
    tris = np.empty((2 * len(k), 3), np.int64)
    tris[0::2], tris[1::2] = tri_a, tri_b
    return TriMesh(pts, tris, st, np.repeat(own[k], 2)).compacted().without_degenerate()


def take(lines: Polylines, idx: np.ndarray) -> Polylines:
    """The polylines ``idx`` (in that order) as a new packed set."""
    idx = np.asarray(idx, np.int64)
    counts = np.diff(lines.starts)[idx]
    starts = np.zeros(len(idx) + 1, np.int64)
    np.cumsum(counts, out=starts[1:])
    gather = np.repeat(lines.starts[:-1][idx] - starts[:-1], counts) + np.arange(int(starts[-1]))
    return Polylines(lines.points[gather], starts)


def end_frames(lines: Polylines) -> tuple[np.ndarray, np.ndarray]:
    """End point (n, 3) and unit direction of the last segment (n, 2) of every polyline."""
    last = lines.starts[1:] - 1
    d = lines.points[last, :2] - lines.points[last - 1, :2]
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return lines.points[last], d
