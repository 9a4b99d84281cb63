"""Meshing primitives against closed-form areas: strips, dashes, constrained triangulation,
prisms, reversible prim names."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from pxr import Tf

from citysim_twin.export import polygons, strips
from citysim_twin.export.mesh import split_by_owner
from citysim_twin.export.names import escape_prim_name, unescape_prim_name
from citysim_twin.export.strips import Polylines


def test_straight_strip_area_and_uvs():
    lines = Polylines.from_list([[(0, 0), (10, 0), (25, 0)], [(0, 5), (0, 25)]])
    m = strips.strip_mesh(lines, np.array([1.6, 1.75]))
    areas = {k: v.face_areas().sum() for k, v in split_by_owner(m).items()}
    assert areas[0] == pytest.approx(25 * 3.2)
    assert areas[1] == pytest.approx(20 * 3.5)
    assert (m.face_normals()[:, 2] > 0.999).all()
    assert m.st[:, 1].max() == pytest.approx(25.0)  # t = arc length [m]


def test_mitred_bend_matches_buffer():
    pts = [(0, 0), (20, 0), (35, 12), (40, 30)]
    m = strips.strip_mesh(Polylines.from_list([pts]), np.array([1.5]))
    ref = shapely.buffer(shapely.LineString(pts), 1.5, cap_style="flat", join_style="mitre")
    mesh_poly = shapely.union_all([shapely.Polygon(t) for t in m.points[m.tris][:, :, :2]])
    assert shapely.area(shapely.symmetric_difference(mesh_poly, ref)) < 1e-6 * ref.area + 1e-6


def test_duplicate_points_give_no_degenerate_faces():
    lines, kept = Polylines.from_list([[(0, 0), (0, 0), (5, 0), (5, 0), (9, 0)], [(3, 3)]]).cleaned()
    assert list(kept) == [0]
    m = strips.strip_mesh(lines, np.array([1.0]))
    assert m.face_areas().min() > 1e-3


def test_dashes_cover_the_dash_fraction():
    length = 120.0
    m = strips.dashed_strip_mesh(Polylines.from_list([[(0, 0), (length, 0)]]), 0.075, dash=3.0, gap=9.0)
    assert m.face_areas().sum() == pytest.approx(10 * 3.0 * 0.15)  # 10 full periods of 12 m
    starts = np.unique(np.round(m.points[:, 0], 6))
    assert 12.0 in starts and 15.0 in starts and 13.0 not in starts


def test_constrained_triangulation_keeps_holes_and_concavity():
    outer = [(0, 0), (40, 0), (40, 40), (20, 10), (0, 40)]  # concave
    hole = [(5, 2), (10, 2), (10, 6), (5, 6)]
    poly = shapely.Polygon(outer, [hole])
    tri = polygons.triangulate(np.array([poly]), np.array([0]))
    tri_polys = [shapely.Polygon(t) for t in tri.points[tri.tris][:, :, :2]]
    assert tri.face_areas().sum() == pytest.approx(poly.area)  # no overlaps, nothing missing
    assert shapely.union_all(tri_polys).symmetric_difference(poly).area < 1e-6
    assert (tri.face_normals()[:, 2] > 0).all()


def test_self_intersecting_ring_is_repaired():
    parts, owner = polygons.valid_polygons([[(0, 0), (2, 2), (2, 0), (0, 2)]])
    assert len(parts) == 2 and (owner == 0).all()
    assert shapely.area(parts).sum() == pytest.approx(2.0)


def test_prism_walls_face_outwards_and_close_the_volume():
    sq = shapely.Polygon([(0, 0), (0, 4), (3, 4), (3, 0)])  # clockwise on purpose
    roofs, walls = polygons.prisms(np.array([sq]), np.array([0]), np.array([0.0]), np.array([10.0]))
    assert roofs.points[:, 2].min() == pytest.approx(10.0)
    assert walls.face_areas().sum() == pytest.approx(2 * (3 + 4) * 10)
    centre = walls.points[walls.tris].mean(axis=1)[:, :2] - (1.5, 2.0)
    assert (np.sum(centre * walls.face_normals()[:, :2], axis=1) > 0).all()


@given(st.text(max_size=30))
@settings(max_examples=300, deadline=None)
def test_prim_name_escape_is_valid_and_reversible(text):
    name = escape_prim_name(text)
    assert Tf.IsValidIdentifier(name)
    assert unescape_prim_name(name) == text


def test_prim_names_do_not_collide_where_tf_does():
    ids = ["-12#0", "-12_0", "_12#0", "12#0", ":J3_0_0", "a-b", "a#b"]
    assert len({escape_prim_name(i) for i in ids}) == len(ids)
    assert Tf.MakeValidIdentifier("a-b") == Tf.MakeValidIdentifier("a#b")


def test_lane_change_restrictions_make_solid_lines(tmp_path):
    """SUMO changeLeft/changeRight (lane relations) decide dashed vs solid lane lines."""
    import shutil
    import subprocess

    from citysim_twin.export.netgeom import read_net_geometry
    from citysim_twin.export.scene import build_scene

    (tmp_path / "n.nod.xml").write_text(
        '<nodes><node id="a" x="0" y="0"/><node id="b" x="200" y="0"/><node id="c" x="400" y="0"/></nodes>')
    (tmp_path / "n.edg.xml").write_text(
        '<edges><edge id="free" from="a" to="b" numLanes="2"/>'
        '<edge id="nochange" from="b" to="c" numLanes="2"><lane index="0" changeLeft="emergency"/>'
        "</edge></edges>")
    net = tmp_path / "n.net.xml"
    subprocess.run([shutil.which("netconvert"), "-n", str(tmp_path / "n.nod.xml"), "-e",
                    str(tmp_path / "n.edg.xml"), "--no-warnings", "-o", str(net)], check=True)
    geom = read_net_geometry(net)
    assert geom.lane_change[geom.lane_ids.index("nochange_0")].tolist() == [False, True]
    parts = {p.sid: p.mesh for p in build_scene(geom).parts if p.group == "Markings"}
    dashed, solid = parts["dashed_white"].points, parts["solid_white"].points
    border_y = 0.5 * (geom.lanes.points[0, 1] + geom.lanes.points[2, 1])  # between the two lanes
    assert dashed[:, 0].max() <= 200.0 + 1e-6  # dashes only where changing is allowed
    middle = solid[np.abs(solid[:, 1] - border_y) < 0.2]
    assert middle[:, 0].min() >= 200.0 - 1e-6 and middle[:, 0].max() == pytest.approx(400.0, abs=0.5)


def test_triangulation_heights_per_owner_with_dropped_polygons():
    """Owner indices may skip dropped (degenerate) outlines; heights stay with their owner."""
    parts, owner = polygons.valid_polygons([[(0, 0), (4, 0), (4, 4)], [(0, 0), (1, 0), (2, 0)],
                                            [(10, 0), (14, 0), (14, 4), (10, 4)], [(5, 5), (5, 5), (5, 5)]])
    assert list(owner) == [0, 2]
    tri = polygons.triangulate(parts, owner, np.array([1.0, 2.0, 3.0, 4.0]))
    z_by_owner = {o: set(tri.points[tri.tris[tri.face_owner == o]].reshape(-1, 3)[:, 2]) for o in (0, 2)}
    assert z_by_owner == {0: {1.0}, 2: {3.0}}


@given(
    st.lists(st.floats(-1.2, 1.2), min_size=1, max_size=8),
    st.lists(st.floats(0.3, 30.0), min_size=8, max_size=8),
    st.floats(1.0, 2.5),
)
@settings(max_examples=60, deadline=None)
def test_random_polyline_strips_match_buffers_and_face_up(turns, steps, half):
    heading, pts = 0.0, [(0.0, 0.0)]
    for turn, step in zip(turns, steps):
        heading += turn
        pts.append((pts[-1][0] + step * np.cos(heading), pts[-1][1] + step * np.sin(heading)))
    m = strips.strip_mesh(Polylines.from_list([pts]), np.array([half]))
    assert m.n_faces > 0
    assert (m.face_normals()[:, 2] > 0).all()
    covered = shapely.union_all([shapely.Polygon(t) for t in m.points[m.tris][:, :, :2]])
    ref = shapely.buffer(shapely.LineString(pts), half, cap_style="flat", join_style="mitre",
                         mitre_limit=strips.MITER_LIMIT)
    iou = shapely.intersection(covered, ref).area / shapely.union(covered, ref).area
    assert iou > 0.99
