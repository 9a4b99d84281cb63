"""USD export of a real OSM extract with buildings (Pasadena, I-210 + arterials): every
UsdValidation validator, topology, degenerate faces, extents, georeference, road coverage."""

from __future__ import annotations

import json

import numpy as np
import pytest
import sumolib
from export_helpers import PASADENA_CENTRE, PASADENA_OSM, netconvert_osm
from pxr import Sdf, Tf, Usd, UsdGeom, UsdSemantics
from pyproj import Geod, Transformer

from citysim_twin.export.names import unescape_prim_name
from citysim_twin.export.netgeom import read_net_geometry
from citysim_twin.export.pipeline import REPORT_NAME, export_network
from citysim_twin.export.usd_stage import GEOREF_KEY
from citysim_twin.export.validate import (
    check_meshes,
    open_stage,
    raster_iou,
    reference_road_polygons,
    stage_triangles,
    usd_validation_errors,
)

REPORT_KEYS = {"prims", "meshes", "triangles", "bytes", "seconds", "validation_errors"}


@pytest.fixture(scope="module")
def pasadena_net(tmp_path_factory):
    out = tmp_path_factory.mktemp("pasadena_net") / "pasadena.net.xml"
    return netconvert_osm(PASADENA_OSM, out, *PASADENA_CENTRE)


@pytest.fixture(scope="module")
def pasadena_export(pasadena_net, tmp_path_factory):
    out = tmp_path_factory.mktemp("pasadena_export")
    result = export_network(pasadena_net, out, "pasadena", osm_file=PASADENA_OSM)
    return result, open_stage(result.files["usd"][0])


def test_report_and_files(pasadena_export):
    result, _ = pasadena_export
    report = json.loads((result.files["report"][0]).read_text())
    assert set(report) == REPORT_KEYS
    assert report["validation_errors"] == 0
    assert report["triangles"] > 10_000 and report["meshes"] > 400
    assert report["bytes"] == result.files["usd"][0].stat().st_size
    assert result.files["usd"][0].suffix == ".usdc"
    xodr = result.files["xodr"][0].read_text()
    assert "<OpenDRIVE>" in xodr and "generated on" not in xodr and "+proj=tmerc" in xodr
    assert result.files["report"][0].name == REPORT_NAME


def test_opendrive_is_in_the_local_frame(pasadena_export, pasadena_net):
    import re

    result, _ = pasadena_export
    header = re.search(r"<header [^>]*>", result.files["xodr"][0].read_text()).group(0)
    west, south = (float(re.search(f'{k}="([^"]+)"', header).group(1)) for k in ("west", "south"))
    geom = read_net_geometry(pasadena_net)
    assert west == pytest.approx(geom.bounds[0], abs=0.02)
    assert south == pytest.approx(geom.bounds[1], abs=0.02)


def test_every_usd_validator_passes(pasadena_export):
    _, stage = pasadena_export
    assert usd_validation_errors(stage) == []


def test_mesh_topology_degenerate_faces_and_extents(pasadena_export):
    _, stage = pasadena_export
    check = check_meshes(stage)
    assert check.errors == []
    assert check.meshes > 400
    # extents independently: authored extent == bounds of the points for every mesh
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            pts = np.asarray(mesh.GetPointsAttr().Get())
            ext = np.asarray(mesh.GetExtentAttr().Get())
            np.testing.assert_allclose(ext, [pts.min(0), pts.max(0)], atol=1e-4)
            assert UsdGeom.Mesh.ValidateTopology(
                mesh.GetFaceVertexIndicesAttr().Get(), mesh.GetFaceVertexCountsAttr().Get(), len(pts)
            )[0]


def test_stage_conventions(pasadena_export):
    _, stage = pasadena_export
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert Usd.ModelAPI(stage.GetDefaultPrim()).GetKind() == "assembly"
    labels = set()
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            assert mesh.GetSubdivisionSchemeAttr().Get() == "none"
            assert len(mesh.GetNormalsAttr().Get()) == len(mesh.GetFaceVertexCountsAttr().Get())
            st = UsdGeom.PrimvarsAPI(prim).GetPrimvar("st")
            assert st and len(st.Get()) == len(mesh.GetPointsAttr().Get())
            assert prim.HasAPI(UsdSemantics.LabelsAPI, "class")
            labels |= set(UsdSemantics.LabelsAPI(prim, "class").GetLabelsAttr().Get())
            material = prim.GetRelationship("material:binding").GetTargets()[0]
            shader = stage.GetPrimAtPath(material.AppendChild("PreviewSurface"))
            assert shader.GetAttribute("info:id").Get() == "UsdPreviewSurface"
    assert {"road", "junction", "lane_marking", "stop_line", "sidewalk", "curb", "crosswalk",
            "building", "ground"} <= labels
    signals = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Signals"))
    assert len(signals.GetPositionsAttr().Get()) == len(signals.GetProtoIndicesAttr().Get()) > 10
    # authored instancer extent == USD's own computation over every instance
    computed = signals.ComputeExtentAtTime(Usd.TimeCode.Default(), Usd.TimeCode.Default())
    np.testing.assert_allclose(np.asarray(signals.GetExtentAttr().Get()), np.asarray(computed), atol=1e-4)


def test_sumo_ids_behind_valid_reversible_prim_names(pasadena_export, pasadena_net):
    _, stage = pasadena_export
    lanes = stage.GetPrimAtPath("/World/Map/Lanes")
    ids = []
    for prim in lanes.GetChildren():
        assert Tf.IsValidIdentifier(prim.GetName())
        sumo_id = prim.GetAttribute("sumo:id").Get()
        assert unescape_prim_name(prim.GetName()) == sumo_id
        ids.append(sumo_id)
    net = sumolib.net.readNet(str(pasadena_net))
    assert set(ids) == {lane.getID() for e in net.getEdges() for lane in e.getLanes()}


def test_georeference_maps_a_lane_point_to_its_lat_lon(pasadena_export, pasadena_net):
    _, stage = pasadena_export
    info = stage.GetRootLayer().customLayerData[GEOREF_KEY]
    geo = stage.GetPrimAtPath("/World/CesiumGeoreference")
    assert geo.GetAttribute("cesium:georeferenceOrigin:latitude").Get() == pytest.approx(info["origin_lat"])
    to_wgs = Transformer.from_crs(info["proj4"], "EPSG:4326", always_xy=True)
    net = sumolib.net.readNet(str(pasadena_net))
    geod = Geod(ellps="WGS84")
    checked = 0
    for lane_id in ("173381921_0", "-405545891_1", "185735872_0"):
        lane = net.getLane(lane_id)
        x, y = lane.getShape()[0]
        truth_lon, truth_lat = net.convertXY2LonLat(x, y)
        mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/World/Map/Lanes/{_escaped(lane_id)}"))
        pts = np.asarray(mesh.GetPointsAttr().Get(), float)
        centre = 0.5 * (pts[0] + pts[1])  # right and left edge at the first shape point
        lon, lat = to_wgs.transform(centre[0], centre[1])
        _, _, dist = geod.inv(lon, lat, truth_lon, truth_lat)
        assert dist < 0.1, (lane_id, dist)
        checked += 1
    assert checked == 3


def _escaped(text):
    from citysim_twin.export.names import escape_prim_name

    return escape_prim_name(text)


def test_top_down_coverage_of_the_road_area(pasadena_export, pasadena_net):
    _, stage = pasadena_export
    geom = read_net_geometry(pasadena_net)
    iou = raster_iou(list(stage_triangles(stage)), reference_road_polygons(geom), cell=0.25)
    assert iou >= 0.95


def test_buildings_are_extruded_from_osm(pasadena_export):
    _, stage = pasadena_export
    buildings = stage.GetPrimAtPath("/World/Map/Buildings").GetChildren()
    assert len(buildings) >= 100
    tall = [b for b in buildings if b.GetAttribute("osm:id").Get() and b.GetAttribute("height_m").Get() == 12.8]
    assert tall
    top = np.asarray(UsdGeom.Mesh(tall[0]).GetPointsAttr().Get())[:, 2].max()
    assert top == pytest.approx(12.8, abs=1e-4)


def test_deterministic_usda_and_tiles(pasadena_net, tmp_path):
    a = export_network(pasadena_net, tmp_path / "a", "p", validate=False)
    b = export_network(pasadena_net, tmp_path / "b", "p", validate=False)
    for kind in ("usd", "xodr", "gltf"):
        assert a.files[kind][0].read_bytes() == b.files[kind][0].read_bytes(), kind
    text = export_network(pasadena_net, tmp_path / "t", "p", formats=("usd",), usda=True)
    assert text.files["usd"][0].suffix == ".usda"
    assert text.files["usd"][0].read_text().startswith("#usda")
    tiled = export_network(pasadena_net, tmp_path / "tiles", "p", formats=("usd",),
                           tile_size=400.0, tile_threshold=1000)
    assert len(tiled.files["tiles"]) > 4
    assert tiled.report["validation_errors"] == 0
    assert tiled.report["triangles"] == text.report["triangles"]
    stage = Usd.Stage.Open(str(tiled.files["usd"][0]), Usd.Stage.LoadNone)
    holders = stage.GetPrimAtPath("/World/Map").GetChildren()
    assert all(p.HasAuthoredPayloads() and Usd.ModelAPI(p).GetKind() == "component" for p in holders)
    assert all(UsdGeom.ModelAPI(p).GetExtentsHintAttr().Get() for p in holders)


def test_gltf_is_y_up_and_matches(pasadena_export):
    import trimesh

    result, stage = pasadena_export
    scene = trimesh.load(result.files["gltf"][0])
    usd_tris = sum(len(UsdGeom.Mesh(p).GetFaceVertexCountsAttr().Get())
                   for p in stage.Traverse() if p.IsA(UsdGeom.Mesh))
    assert sum(len(g.faces) for g in scene.geometry.values()) == usd_tris
    lo, hi = scene.bounds
    assert hi[1] - lo[1] < 50  # heights (buildings) on +Y, the map spread over X/Z
    assert hi[2] - lo[2] > 1000


def test_signal_heads_sit_over_stop_lines_facing_traffic(pasadena_export, pasadena_net):
    _, stage = pasadena_export
    pi = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Signals"))
    names = [p.name for p in pi.GetPrototypesRel().GetTargets()]
    head = names.index("SignalHead")
    xforms = pi.ComputeInstanceTransformsAtTime(Usd.TimeCode.Default(), Usd.TimeCode.Default())
    proto = np.asarray(pi.GetProtoIndicesAttr().Get())
    net = sumolib.net.readNet(str(pasadena_net))
    ox, oy = net.getLocationOffset()
    ends = []
    for e in net.getEdges():
        if e.getToNode().getType().startswith("traffic_light"):
            for lane in e.getLanes():
                if lane.allows("passenger"):
                    (x0, y0), (x1, y1) = lane.getShape()[-2:]
                    d = np.array([x1 - x0, y1 - y0]) / np.hypot(x1 - x0, y1 - y0)
                    ends.append((x1 - ox, y1 - oy, *d))
    ends = np.asarray(ends)
    heads = [np.asarray(xforms[int(i)]) for i in np.flatnonzero(proto == head)]
    assert len(heads) == len(ends)
    for m in heads:
        pos, facing = m[3, :2], m[0, :2] / np.hypot(*m[0, :2])  # rows: 3 = translation, 0 = +x
        k = np.argmin(np.hypot(*(ends[:, :2] - pos).T))
        assert np.hypot(*(ends[k, :2] - pos)) < 0.01
        assert facing @ ends[k, 2:] == pytest.approx(-1.0, abs=1e-4)
