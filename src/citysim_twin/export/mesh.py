"""Triangle meshes of the export: :class:`TriMesh` (points, faces, UVs, owner of every face)
and the operations on whole meshes (:func:`concat`, :func:`split_by_owner`).

The mesh builders (:mod:`~citysim_twin.export.strips` for lanes and markings,
:mod:`~citysim_twin.export.polygons` for junctions and buildings) both produce these meshes;
they live here, below both, so neither builder imports the other's module for them.
Units are metres in the export's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TriMesh:
    """Triangles: ``points`` (n, 3) float64 [m], ``tris`` (m, 3) int, ``st`` (n, 2) UVs [m],
    ``face_owner`` (m,) index of the source item (lane, junction, building) of every face."""

    points: np.ndarray
    tris: np.ndarray
    st: np.ndarray
    face_owner: np.ndarray

    @classmethod
    def empty(cls) -> TriMesh:
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros((0, 2)), np.zeros(0, np.int64))

    @property
    def n_faces(self) -> int:
        return len(self.tris)

    def compacted(self) -> TriMesh:
        """Drop unreferenced points (renumbering the triangles)."""
        used = np.zeros(len(self.points), bool)
        used[self.tris.ravel()] = True
        remap = np.cumsum(used) - 1
        return TriMesh(self.points[used], remap[self.tris], self.st[used], self.face_owner)

    def select_owner(self, owner: int) -> TriMesh:
        """The faces of one owner as a self-contained mesh."""
        return self.select_faces(self.face_owner == owner)

    def select_faces(self, mask: np.ndarray) -> TriMesh:
        return TriMesh(self.points, self.tris[mask], self.st, self.face_owner[mask]).compacted()

    def _face_cross(self) -> np.ndarray:
        p = self.points
        a = p[self.tris[:, 1]] - p[self.tris[:, 0]]
        b = p[self.tris[:, 2]] - p[self.tris[:, 0]]
        return np.column_stack([
            a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1],
            a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
            a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0],
        ])

    def face_normals(self) -> np.ndarray:
        """Unit normal of every face (right-hand rule over the vertex order)."""
        n = self._face_cross()
        norm = np.sqrt(np.einsum("ij,ij->i", n, n))[:, None]
        return n / np.where(norm > 0, norm, 1.0)

    def face_areas(self) -> np.ndarray:
        n = self._face_cross()
        return 0.5 * np.sqrt(np.einsum("ij,ij->i", n, n))

    def without_degenerate(self, min_area: float = 1e-6) -> TriMesh:
        """Drop faces with an area below ``min_area`` [m²] or a repeated vertex."""
        t = self.tris
        ok = (t[:, 0] != t[:, 1]) & (t[:, 1] != t[:, 2]) & (t[:, 0] != t[:, 2])
        ok &= self.face_areas() >= min_area
        return self.select_faces(ok) if not ok.all() else self

    def lifted(self, dz: float) -> TriMesh:
        pts = self.points.copy()
        pts[:, 2] += dz
        return TriMesh(pts, self.tris, self.st, self.face_owner)


def concat(meshes: list[TriMesh], owner_offsets: list[int] | None = None) -> TriMesh:
    """One mesh from many (indices shifted; ``face_owner`` shifted by ``owner_offsets``)."""
    meshes = [m for m in meshes]
    if not meshes:
        return TriMesh.empty()
    base = np.cumsum([0] + [len(m.points) for m in meshes[:-1]])
    offs = owner_offsets or [0] * len(meshes)
    return TriMesh(
        np.concatenate([m.points for m in meshes]),
        np.concatenate([m.tris + b for m, b in zip(meshes, base)]).astype(np.int64),
        np.concatenate([m.st for m in meshes]),
        np.concatenate([m.face_owner + o for m, o in zip(meshes, offs)]),
    )


def split_by_owner(mesh: TriMesh) -> dict[int, TriMesh]:
    """Self-contained meshes per ``face_owner`` value, in owner order.

    Vectorised when no vertex is shared between owners (true for every mesh built here): one
    stable sort of faces and vertices by owner, then each owner's piece is a slice.
    """
    if mesh.n_faces == 0:
        return {}
    n = len(mesh.points)
    face_order = np.argsort(mesh.face_owner, kind="stable")
    owners = mesh.face_owner[face_order]
    tris = mesh.tris[face_order]
    vertex_owner = np.full(n, -1, np.int64)
    vertex_owner[tris.ravel()] = np.repeat(owners, 3)
    if not np.array_equal(vertex_owner[tris], np.repeat(owners, 3).reshape(-1, 3)):
        return _split_shared(mesh)
    used = vertex_owner >= 0
    v_idx = np.flatnonzero(used)
    v_order = v_idx[np.argsort(vertex_owner[v_idx], kind="stable")]
    v_owner = vertex_owner[v_order]
    f_cuts = np.flatnonzero(np.diff(owners)) + 1
    f_bounds = np.concatenate([[0], f_cuts, [len(owners)]])
    group_ids = owners[f_bounds[:-1]]
    v_bounds = np.searchsorted(v_owner, np.concatenate([group_ids, [group_ids[-1] + 1]]))
    local = np.empty(n, np.int64)
    local[v_order] = np.arange(len(v_order)) - np.repeat(v_bounds[:-1], np.diff(v_bounds))
    tris_local = local[tris]
    pts, st = mesh.points[v_order], mesh.st[v_order]
    out: dict[int, TriMesh] = {}
    for g, (fa, fb, va, vb) in enumerate(zip(f_bounds[:-1], f_bounds[1:], v_bounds[:-1], v_bounds[1:])):
        out[int(group_ids[g])] = TriMesh(pts[va:vb], tris_local[fa:fb], st[va:vb], owners[fa:fb])
    return out


def _split_shared(mesh: TriMesh) -> dict[int, TriMesh]:
    """:func:`split_by_owner` for meshes whose owners share vertices (copies them per owner)."""
    order = np.argsort(mesh.face_owner, kind="stable")
    owners = mesh.face_owner[order]
    tris = mesh.tris[order]
    cuts = np.flatnonzero(np.diff(owners)) + 1
    bounds = np.concatenate([[0], cuts, [len(owners)]])
    out: dict[int, TriMesh] = {}
    for a, b in zip(bounds[:-1], bounds[1:]):
        used, inverse = np.unique(tris[a:b].ravel(), return_inverse=True)
        out[int(owners[a])] = TriMesh(mesh.points[used], inverse.reshape(-1, 3), mesh.st[used], owners[a:b])
    return out
