"""Write a :class:`~citysim_twin.export.scene.Scene` as a USD stage (usd-core, Sdf-level API).

Layout::

    /World                      Xform, kind=assembly, defaultPrim
      /CesiumGeoreference       cesium:georeferenceOrigin:{latitude,longitude,height}, proj string
      /Looks/<material>         UsdPreviewSurface materials
      /Ground                   Mesh
      /Map                      Xform, kind=group
        /<Group>/<escaped id>   Mesh per lane / junction / building; merged markings per tile
      /Map/Tile_x<i>_y<j>       (tiled maps) Xform, kind=component, payload of tiles/<tile>.usdc
      /Signals                  PointInstancer (Pole, MastArm, SignalHead prototypes)

Stage metadata: upAxis Z, metersPerUnit 1, kilogramsPerUnit 1; custom layer data
``citysimTwin:georeference`` (proj string, origin lat/lon, netOffset, frame description).
Every mesh has ``subdivisionScheme = none``, uniform normals, vertex ``primvars:st`` [m], extent,
a bound material and a ``SemanticsLabelsAPI:class`` label; SUMO/OSM ids are kept as
``sumo:id``/``osm:id`` attributes behind reversibly escaped prim names
(:mod:`citysim_twin.export.names`). Authoring goes through ``Sdf`` inside one change block,
which is several times faster than the ``Usd`` API for thousands of prims.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from citysim_twin.export.mesh import concat
from citysim_twin.export.names import escape_prim_name
from citysim_twin.export.scene import MATERIALS, Part, Props, Scene

log = logging.getLogger(__name__)

GEOREF_KEY = "citysimTwin:georeference"


def _tile_name(tile: tuple[int, int]) -> str:
    return escape_prim_name(f"Tile_x{tile[0]}_y{tile[1]}")


class StageWriter:
    """Thin helpers over Sdf specs of one layer (prims, attributes, relationships)."""

    def __init__(self, layer):
        from pxr import Sdf  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

        self.Sdf = Sdf
        self.layer = layer

    def prim(self, path: str, type_name: str = "", kind: str | None = None, api: list[str] | None = None):
        Sdf = self.Sdf
        spec = Sdf.CreatePrimInLayer(self.layer, path)
        spec.specifier = Sdf.SpecifierDef
        spec.typeName = type_name
        if kind:
            spec.SetInfo("kind", kind)
        if api:
            spec.SetInfo("apiSchemas", Sdf.TokenListOp.Create(prependedItems=api))
        return spec

    def attr(self, spec, name, type_name, value, *, uniform=False, custom=False, interpolation=None):
        Sdf = self.Sdf
        var = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
        a = Sdf.AttributeSpec(spec, name, getattr(Sdf.ValueTypeNames, type_name), var, custom)
        if value is not None:
            a.default = value
        if interpolation:
            a.SetInfo("interpolation", interpolation)
        return a

    def rel(self, spec, name, target: str):
        r = self.Sdf.RelationshipSpec(spec, name, False)
        r.targetPathList.explicitItems = [self.Sdf.Path(target)]
        return r


def set_stage_metadata(layer, georef_info: dict | None) -> None:
    """Z up, metres, kilograms, ``/World`` default prim and the georeference layer data."""
    layer.defaultPrim = "World"
    layer.pseudoRoot.SetInfo("upAxis", "Z")
    layer.pseudoRoot.SetInfo("metersPerUnit", 1.0)
    layer.pseudoRoot.SetInfo("kilogramsPerUnit", 1.0)
    if georef_info is not None:
        from pxr import Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

        data = {k: Vt.DoubleArray(v) if isinstance(v, list) else v for k, v in georef_info.items()}
        layer.customLayerData = {GEOREF_KEY: data}


def _write_materials(w: StageWriter, root: str) -> None:
    from pxr import Gf  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    w.prim(f"{root}/Looks", "Scope")
    for name, (rgb, rough) in MATERIALS.items():
        mpath = f"{root}/Looks/{name}"
        m = w.prim(mpath, "Material")
        s = w.prim(f"{mpath}/PreviewSurface", "Shader")
        w.attr(s, "info:id", "Token", "UsdPreviewSurface", uniform=True)
        w.attr(s, "inputs:diffuseColor", "Color3f", Gf.Vec3f(*rgb))
        w.attr(s, "inputs:roughness", "Float", float(rough))
        w.attr(s, "inputs:metallic", "Float", 0.0)
        w.attr(s, "outputs:surface", "Token", None)
        out = w.attr(m, "outputs:surface", "Token", None)
        out.connectionPathList.explicitItems = [w.Sdf.Path(f"{mpath}/PreviewSurface.outputs:surface")]


def _write_mesh(w: StageWriter, path: str, part: Part, looks: str, normals=None) -> None:
    from pxr import Gf, Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    mesh = part.mesh
    spec = w.prim(path, "Mesh", api=["MaterialBindingAPI", "SemanticsLabelsAPI:class"])
    pts = mesh.points.astype(np.float32)
    w.attr(spec, "points", "Point3fArray", Vt.Vec3fArray.FromNumpy(pts))
    w.attr(spec, "faceVertexCounts", "IntArray", Vt.IntArray.FromNumpy(np.full(mesh.n_faces, 3, np.int32)))
    w.attr(spec, "faceVertexIndices", "IntArray", Vt.IntArray.FromNumpy(mesh.tris.astype(np.int32).ravel()))
    normals = part.mesh.face_normals() if normals is None else normals
    w.attr(spec, "normals", "Normal3fArray", Vt.Vec3fArray.FromNumpy(normals.astype(np.float32)),
           interpolation="uniform")
    w.attr(spec, "primvars:st", "TexCoord2fArray", Vt.Vec2fArray.FromNumpy(mesh.st.astype(np.float32)),
           interpolation="vertex")
    w.attr(spec, "subdivisionScheme", "Token", "none", uniform=True)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    w.attr(spec, "extent", "Float3Array",
           Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
    w.rel(spec, "material:binding", f"{looks}/{part.material}")
    w.attr(spec, "semantics:labels:class", "TokenArray", Vt.TokenArray([part.semantic]))
    _custom_attrs(w, spec, part.attrs)


def _custom_attrs(w: StageWriter, spec, attrs: dict) -> None:
    from pxr import Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    for key, value in attrs.items():
        if isinstance(value, bool):
            w.attr(spec, key, "Bool", value, custom=True)
        elif isinstance(value, int):
            w.attr(spec, key, "Int", value, custom=True)
        elif isinstance(value, float):
            w.attr(spec, key, "Double", value, custom=True)
        elif isinstance(value, (list, tuple)):
            w.attr(spec, key, "StringArray", Vt.StringArray([str(v) for v in value]), custom=True)
        else:
            w.attr(spec, key, "String", str(value), custom=True)


def batched_face_normals(meshes) -> list[np.ndarray]:
    """Face normals of many meshes in one vectorised pass (cheaper than one call per mesh)."""
    if not meshes:
        return []
    big = concat(list(meshes))
    normals = big.face_normals()
    return np.split(normals, np.cumsum([m.n_faces for m in meshes])[:-1])


def _write_parts(w: StageWriter, parent: str, parts: list[Part], looks: str) -> None:
    groups: dict[str, set[str]] = {}
    normals = batched_face_normals([p.mesh for p in parts])
    for part, nrm in zip(parts, normals):
        names = groups.setdefault(part.group, set())
        if not names:
            w.prim(f"{parent}/{part.group}", "Xform")
        name = escape_prim_name(part.sid)
        base, k = name, 1
        while name in names:  # merged parts may repeat a name within a group (one per tile)
            name = f"{base}_{k}"
            k += 1
        names.add(name)
        _write_mesh(w, f"{parent}/{part.group}/{name}", part, looks, nrm)


PROTOTYPES = {
    # name: (gprim type, material, semantic class, translate, scale, half size of the gprim)
    "Pole": ("Cylinder", "signal_metal", "pole", (0.0, 0.0, 3.0), (1.0, 1.0, 1.0), (0.12, 0.12, 3.0)),
    "MastArm": ("Cube", "signal_metal", "pole", (0.5, 0.0, 0.0), (1.0, 0.15, 0.15), (0.5, 0.5, 0.5)),
    "SignalHead": ("Cube", "signal_head", "traffic_light", (0.0, 0.0, 0.0), (0.35, 0.35, 1.0),
                   (0.5, 0.5, 0.5)),
}
"""Signal hardware prototypes [m]: a 6 m pole standing on the origin, a unit-length mast arm
along +x (scaled per instance to the approach width), a 0.35 × 0.35 × 1 m head."""


def _quaternions(yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(k, real) parts of the rotations about +z by ``yaw`` [rad] in float precision, as stored
    in ``orientationsf`` (the half-precision ``orientations`` would tilt a 15 m arm by ~3 mm)."""
    return np.sin(yaw / 2.0).astype(np.float32), np.cos(yaw / 2.0).astype(np.float32)


def props_extent(props: Props) -> tuple[np.ndarray, np.ndarray]:
    """Exact bounds (lo, hi) [m] of all instances: each prototype box, scaled, turned by its yaw
    and moved to its position (the PointInstancer transform order)."""
    boxes = []
    for name in props.prototypes:
        _, _, _, tr, sc, half = PROTOTYPES[name]
        h = np.asarray(half) * sc
        lo, hi = np.asarray(tr) - h, np.asarray(tr) + h
        boxes.append(np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])
                               for z in (lo[2], hi[2])]))
    corners = np.stack(boxes)[props.proto_index] * props.scale[:, None, :]  # (n, 8, 3)
    # the stored quaternion, turned into a matrix as Gf does (1 - 2z², 2zw)
    qz, qw = (q.astype(np.float64) for q in _quaternions(props.yaw))
    c, s = (1.0 - 2.0 * qz**2)[:, None], (2.0 * qw * qz)[:, None]
    x = c * corners[..., 0] - s * corners[..., 1] + props.position[:, None, 0]
    y = s * corners[..., 0] + c * corners[..., 1] + props.position[:, None, 1]
    z = corners[..., 2] + props.position[:, None, 2]
    pts = np.stack([x, y, z], axis=-1).reshape(-1, 3)
    return pts.min(axis=0), pts.max(axis=0)


def _write_props(w: StageWriter, path: str, props: Props, looks: str) -> None:
    from pxr import Gf, Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    spec = w.prim(path, "PointInstancer", api=["SemanticsLabelsAPI:class"])
    w.attr(spec, "semantics:labels:class", "TokenArray", Vt.TokenArray(["traffic_light"]))
    w.prim(f"{path}/Prototypes", "Scope")
    paths = []
    for name in props.prototypes:
        typ, mat, label, tr, sc, _half = PROTOTYPES[name]
        ppath = f"{path}/Prototypes/{name}"
        p = w.prim(ppath, typ, api=["MaterialBindingAPI", "SemanticsLabelsAPI:class"])
        if typ == "Cylinder":
            w.attr(p, "radius", "Double", 0.12)
            w.attr(p, "height", "Double", 6.0)
            w.attr(p, "axis", "Token", "Z", uniform=True)
            w.attr(p, "extent", "Float3Array",
                   Vt.Vec3fArray([Gf.Vec3f(-0.12, -0.12, -3), Gf.Vec3f(0.12, 0.12, 3)]))
        else:
            w.attr(p, "size", "Double", 1.0)
            w.attr(p, "extent", "Float3Array",
                   Vt.Vec3fArray([Gf.Vec3f(-0.5, -0.5, -0.5), Gf.Vec3f(0.5, 0.5, 0.5)]))
        w.attr(p, "xformOp:translate", "Double3", Gf.Vec3d(*tr))
        w.attr(p, "xformOp:scale", "Float3", Gf.Vec3f(*sc))
        w.attr(p, "xformOpOrder", "TokenArray", Vt.TokenArray(["xformOp:translate", "xformOp:scale"]),
               uniform=True)
        w.rel(p, "material:binding", f"{looks}/{mat}")
        w.attr(p, "semantics:labels:class", "TokenArray", Vt.TokenArray([label]))
        paths.append(w.Sdf.Path(ppath))
    r = w.Sdf.RelationshipSpec(spec, "prototypes", False)
    r.targetPathList.explicitItems = paths
    w.attr(spec, "protoIndices", "IntArray", Vt.IntArray.FromNumpy(props.proto_index.astype(np.int32)))
    w.attr(spec, "positions", "Point3fArray", Vt.Vec3fArray.FromNumpy(props.position.astype(np.float32)))
    quats = np.zeros((props.count, 4), np.float32)  # (i, j, k, real) for Vt.QuatfArray.FromNumpy
    quats[:, 2], quats[:, 3] = _quaternions(props.yaw)
    w.attr(spec, "orientationsf", "QuatfArray", Vt.QuatfArray.FromNumpy(quats))
    w.attr(spec, "scales", "Float3Array", Vt.Vec3fArray.FromNumpy(props.scale.astype(np.float32)))
    w.attr(spec, "sumo:junctions", "StringArray", Vt.StringArray(props.junction), custom=True)
    if props.count:
        lo, hi = props_extent(props)
        w.attr(spec, "extent", "Float3Array",
               Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))


def write_stage(
    scene: Scene,
    path: Path,
    georef_info: dict,
    *,
    tiled: bool,
) -> list[Path]:
    """Write ``scene`` to ``path`` (.usdc or .usda); tiles (when ``tiled``) go to
    ``<stem>_tiles/<tile>.usdc`` next to it as payloads. Returns every file written.

    Files are written in place (the caller writes into a temporary folder and renames it).
    """
    from pxr import Gf, Sdf, Vt  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    path = Path(path)
    layer = Sdf.Layer.CreateNew(str(path))
    written = [path]
    with Sdf.ChangeBlock():
        w = StageWriter(layer)
        set_stage_metadata(layer, georef_info)
        w.prim("/World", "Xform", kind="assembly")
        g = w.prim("/World/CesiumGeoreference", "CesiumGeoreferencePrim")
        w.attr(g, "cesium:georeferenceOrigin:latitude", "Double", float(georef_info["origin_lat"]),
               custom=True)
        w.attr(g, "cesium:georeferenceOrigin:longitude", "Double", float(georef_info["origin_lon"]),
               custom=True)
        w.attr(g, "cesium:georeferenceOrigin:height", "Double", 0.0, custom=True)
        w.attr(g, "citysim:proj4", "String", georef_info["proj4"], custom=True)
        w.attr(g, "citysim:netOffset", "Double2", Gf.Vec2d(*georef_info["net_offset"]), custom=True)
        _write_materials(w, "/World")
        looks = "/World/Looks"
        ground = [p for p in scene.parts if p.group == "Ground"]
        rest = [p for p in scene.parts if p.group != "Ground"]
        for p in ground:
            _write_mesh(w, "/World/Ground", p, looks)
        w.prim("/World/Map", "Xform", kind="group")
        if not tiled:
            _write_parts(w, "/World/Map", rest, looks)
        else:
            tiles = sorted({p.tile for p in rest})
            tile_dir = path.parent / f"{path.stem}_tiles"
            tile_dir.mkdir(exist_ok=True)
            for t in tiles:
                name = _tile_name(t)
                tparts = [p for p in rest if p.tile == t]
                tpath = tile_dir / f"{name}.usdc"
                _write_tile(tpath, tparts, georef_info)
                written.append(tpath)
                spec = w.prim(f"/World/Map/{name}", "Xform", kind="component")
                rel = f"./{tile_dir.name}/{tpath.name}"
                spec.payloadList.explicitItems = [Sdf.Payload(rel, Sdf.Path("/Tile"))]
                pts = np.concatenate([p.mesh.points for p in tparts]).astype(np.float32)
                lo, hi = pts.min(axis=0), pts.max(axis=0)
                w.attr(spec, "extentsHint", "Float3Array",
                       Vt.Vec3fArray([Gf.Vec3f(*map(float, lo)), Gf.Vec3f(*map(float, hi))]))
        if scene.props.count:
            _write_props(w, "/World/Signals", scene.props, looks)
    layer.Save()
    return written


def _write_tile(path: Path, parts: list[Part], georef_info: dict) -> None:
    """One payload layer: /Tile with its own copy of the materials (self-contained)."""
    from pxr import Sdf  # noqa: PLC0415 (pxr: usd-core, ~0.2 s: CLI start-up)

    layer = Sdf.Layer.CreateNew(str(path))
    with Sdf.ChangeBlock():
        w = StageWriter(layer)
        set_stage_metadata(layer, georef_info)
        layer.defaultPrim = "Tile"
        w.prim("/Tile", "Xform", kind="component")
        _write_materials(w, "/Tile")
        _write_parts(w, "/Tile", parts, "/Tile/Looks")
    layer.Save()
