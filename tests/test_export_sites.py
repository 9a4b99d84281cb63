"""End to end on bundled sites: build (or reuse) the network, export USD + OpenDRIVE + glTF, and
an animated-traffic USD from the bundled (SYNTHETIC) sample; validate it all."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
import sumolib
from pxr import Usd, UsdGeom
from pyproj import Geod

from citysim_twin.cli import main
from citysim_twin.export import usd_frame
from citysim_twin.export.names import escape_prim_name
from citysim_twin.export.netgeom import read_net_geometry
from citysim_twin.export.validate import (
    open_stage,
    raster_iou,
    reference_road_polygons,
    stage_triangles,
)
from citysim_twin.network import ensure_network

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_site_export_validates_and_is_georeferenced(site, tmp_path, capsys):
    assert main(["-q", "export", site, "--out", str(tmp_path)]) == 0
    out = tmp_path / site
    assert {p.name for p in out.iterdir()} >= {f"{site}.usdc", f"{site}.xodr", f"{site}.glb",
                                               "export_report.json"}
    built = ensure_network(site)  # reused from the build the export made
    stage = open_stage(out / f"{site}.usdc")
    geom = read_net_geometry(built.net_file)
    assert raster_iou(list(stage_triangles(stage)), reference_road_polygons(geom)) >= 0.95

    georef, description = usd_frame(built)
    assert "netOffset" in description
    net = sumolib.net.readNet(str(built.net_file))
    lane = max((ln for e in net.getEdges() for ln in e.getLanes()), key=lambda ln: ln.getLength())
    x, y = lane.getShape()[0]
    truth = net.convertXY2LonLat(x, y)
    pts = np.asarray(UsdGeom.Mesh(stage.GetPrimAtPath(
        f"/World/Map/Lanes/{escape_prim_name(lane.getID())}")).GetPointsAttr().Get(), float)
    centre = 0.5 * (pts[0] + pts[1])
    lon, lat = georef.local_to_wgs84(centre[0], centre[1])
    assert Geod(ellps="WGS84").inv(float(lon), float(lat), *truth)[2] < 0.1


def test_animated_traffic_from_the_bundled_sample(tmp_path):
    site = "intersection_a"
    assert main(["-q", "export", site, "--out", str(tmp_path), "--tracks", "sample",
                 "--format", "usd"]) == 0
    stage = Usd.Stage.Open(str(tmp_path / site / f"{site}_traffic.usdc"))
    assert stage.GetTimeCodesPerSecond() == 30.0
    traffic = stage.GetPrimAtPath("/World/Traffic")
    assert traffic.GetAttribute("citysim:synthetic").Get() is True
    vehicles = traffic.GetChildren()
    assert len(vehicles) > 10
    road = shapely.union_all([shapely.Polygon(t[:, :2]) for t in stage_triangles(stage)])
    shapely.prepare(road)
    centres = []
    for v in vehicles:
        tr = v.GetAttribute("xformOp:translate")
        codes = tr.GetTimeSamples()
        centres += [tuple(tr.Get(c))[:2] for c in codes[:: max(1, len(codes) // 5)]]
    c = np.asarray(centres)
    on_road = shapely.contains_xy(road, c[:, 0], c[:, 1]).mean()
    assert on_road > 0.9  # observed boxes land on the exported roads: frames agree
