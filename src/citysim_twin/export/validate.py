"""Checks of a written USD stage: every ``pxr.UsdValidation`` validator, mesh topology,
degenerate faces, extents, and the georeference round trip.

``UsdValidation`` does not look at mesh topology, so :func:`check_meshes` adds
``UsdGeom.Mesh.ValidateTopology``, zero-area/repeated-vertex faces, downward faces on ground
surfaces (roads, junctions, markings, ...) and authored extents against the points.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import shapely
from PIL import Image, ImageDraw

from citysim_twin.export.mesh import TriMesh

log = logging.getLogger(__name__)

MIN_FACE_AREA_M2 = 1e-6
SURFACE_CLASSES = ("road", "junction", "bike_lane", "rail_track", "sidewalk", "lane_marking",
                   "stop_line", "crosswalk", "ground")
"""semantic classes of surfaces seen from above: every face must point up (+z)"""
EXTENT_TOL_M = 1e-3


@dataclass
class StageCheck:
    """Result of :func:`validate_stage`: error strings (empty = valid) and counts."""

    errors: list[str] = field(default_factory=list)
    prims: int = 0
    meshes: int = 0
    triangles: int = 0


def open_stage(path: str | Path):
    from pxr import Usd  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    return Usd.Stage.Open(str(path), Usd.Stage.LoadAll)


def usd_validation_errors(stage) -> list[str]:
    """Messages of every error-level result of all registered UsdValidation validators."""
    from pxr import UsdValidation  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    registry = UsdValidation.ValidationRegistry()
    ctx = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators())
    out = []
    for err in ctx.Validate(stage):
        if err.GetType() == UsdValidation.ValidationErrorType.Error:
            out.append(f"{err.GetName()}: {err.GetMessage()}")
    return out


def mesh_arrays(mesh) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (n,3), faceVertexCounts, faceVertexIndices) of a UsdGeom.Mesh as numpy."""
    pts = np.asarray(mesh.GetPointsAttr().Get() or [], np.float64).reshape(-1, 3)
    counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get() or [], np.int64)
    idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get() or [], np.int64)
    return pts, counts, idx


def check_meshes(stage) -> StageCheck:
    """Topology, degenerate faces, face orientation of ground surfaces and extents of every Mesh
    (in world space: the base map's meshes carry no transforms). Per-mesh reads, then one
    vectorised pass over all triangles."""
    from pxr import UsdGeom, UsdSemantics  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    res = StageCheck()
    paths, all_pts, all_tris, surface = [], [], [], []
    for prim in stage.Traverse():
        res.prims += 1
        if not prim.IsA(UsdGeom.Mesh):
            continue
        res.meshes += 1
        mesh = UsdGeom.Mesh(prim)
        path = prim.GetPath()
        vt_idx = mesh.GetFaceVertexIndicesAttr().Get()
        vt_counts = mesh.GetFaceVertexCountsAttr().Get()
        vt_pts = mesh.GetPointsAttr().Get()
        ok, why = UsdGeom.Mesh.ValidateTopology(vt_idx, vt_counts, len(vt_pts or []))
        if not ok:
            res.errors.append(f"{path}: invalid topology: {why}")
            continue
        pts = np.asarray(vt_pts, np.float64).reshape(-1, 3)
        counts = np.asarray(vt_counts, np.int64)
        if len(counts) and (counts != 3).any():
            res.errors.append(f"{path}: non-triangle faces")
            continue
        extent = mesh.GetExtentAttr().Get()
        if extent is None:
            res.errors.append(f"{path}: no extent")
        elif len(pts):
            ext = np.asarray(extent, float)
            off = max(np.abs(ext[0] - pts.min(axis=0)).max(), np.abs(ext[1] - pts.max(axis=0)).max())
            if off > EXTENT_TOL_M:
                res.errors.append(f"{path}: extent {ext.tolist()} does not match the points")
        if mesh.GetSubdivisionSchemeAttr().Get() != "none":
            res.errors.append(f"{path}: subdivisionScheme is not 'none'")
        labels = UsdSemantics.LabelsAPI(prim, "class").GetLabelsAttr().Get() or []
        paths.append(path)
        all_pts.append(pts)
        all_tris.append(np.asarray(vt_idx, np.int64).reshape(-1, 3))
        surface.append(bool(set(labels) & set(SURFACE_CLASSES)))
    if not paths:
        return res
    n_faces = np.array([len(t) for t in all_tris])
    base = np.cumsum([0] + [len(p) for p in all_pts[:-1]])
    pts = np.concatenate(all_pts)
    tris = np.concatenate([t + b for t, b in zip(all_tris, base)])
    owner = np.repeat(np.arange(len(paths)), n_faces)
    res.triangles = int(len(tris))
    rep = (tris[:, 0] == tris[:, 1]) | (tris[:, 1] == tris[:, 2]) | (tris[:, 0] == tris[:, 2])
    area = TriMesh(pts, tris, np.zeros((len(pts), 2)), owner).face_areas()
    degenerate = np.bincount(owner[rep | (area < MIN_FACE_AREA_M2)], minlength=len(paths))
    down = np.bincount(owner[(cross_z(pts, tris) <= 0) & np.asarray(surface)[owner]], minlength=len(paths))
    for i in np.flatnonzero(degenerate):
        res.errors.append(f"{paths[i]}: {int(degenerate[i])} degenerate face(s)")
    for i in np.flatnonzero(down):
        res.errors.append(f"{paths[i]}: {int(down[i])} face(s) of a ground surface point down")
    return res


def cross_z(pts: np.ndarray, tris: np.ndarray) -> np.ndarray:
    """z of the (unnormalised) face normals: > 0 for faces counter-clockwise seen from above."""
    a = pts[tris[:, 1]] - pts[tris[:, 0]]
    b = pts[tris[:, 2]] - pts[tris[:, 0]]
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


def validate_stage(path: str | Path) -> StageCheck:
    """All checks on the stage at ``path`` (payloads loaded)."""
    stage = open_stage(path)
    res = check_meshes(stage)
    res.errors = usd_validation_errors(stage) + res.errors
    return res


ROAD_CLASSES = ("road", "junction", "bike_lane", "rail_track", "sidewalk")


def stage_triangles(stage, classes: tuple[str, ...] = ROAD_CLASSES) -> np.ndarray:
    """All triangles (n, 3, 3) [m] of the meshes whose semantic class is in ``classes``."""
    from pxr import UsdGeom, UsdSemantics  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    out = []
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.Mesh):
            continue
        labels = UsdSemantics.LabelsAPI(prim, "class").GetLabelsAttr().Get() or []
        if not set(labels) & set(classes):
            continue
        pts, _counts, idx = mesh_arrays(UsdGeom.Mesh(prim))
        out.append(pts[idx.reshape(-1, 3)])
    return np.concatenate(out) if out else np.zeros((0, 3, 3))


def raster_iou(polys_a: list[np.ndarray], polys_b: list[np.ndarray], cell: float = 0.25) -> float:
    """Intersection over union of two top-down rasters [cell m] of filled 2D polygons."""
    allp = np.concatenate([np.asarray(p)[:, :2] for p in list(polys_a) + list(polys_b)])
    lo = allp.min(axis=0) - 2 * cell
    hi = allp.max(axis=0) + 2 * cell
    nx, ny = (int(v) for v in np.ceil((hi - lo) / cell) + 1)
    size = (nx, ny)

    def draw(polys) -> np.ndarray:
        img = Image.new("1", size, 0)
        d = ImageDraw.Draw(img)
        for p in polys:
            q = (np.asarray(p)[:, :2] - lo) / cell
            d.polygon([tuple(v) for v in q], fill=1, outline=1)
        return np.asarray(img, bool)

    a, b = draw(polys_a), draw(polys_b)
    union = np.count_nonzero(a | b)
    return float(np.count_nonzero(a & b) / union) if union else 1.0


def reference_road_polygons(geom) -> list[np.ndarray]:
    """Lane polygons (shapely buffer of each centre-line, flat caps, mitred) and junction
    outlines of a :class:`~citysim_twin.export.netgeom.NetGeometry`: the road area of the net."""
    out = []
    lines, kept = geom.lanes.cleaned()
    for i, k in enumerate(kept):
        pts = lines.points[lines.starts[i] : lines.starts[i + 1], :2]
        buf = shapely.buffer(shapely.LineString(pts), geom.lane_width[k] / 2, cap_style="flat",
                             join_style="mitre", mitre_limit=3.0)
        for part in shapely.get_parts(buf):
            if part.geom_type == "Polygon" and not part.is_empty:
                out.append(np.asarray(part.exterior.coords))
    out += [np.asarray(r) for r in geom.junction_rings if len(r) >= 3]
    return out
