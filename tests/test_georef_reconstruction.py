"""A recording's fitted georeference and the site's map: the bundled reconstruction (drawn from
the lane polygons with the scenario's estimate, so tied to the pixels) is re-placed into the
fitted frame, pixel-exact; a user's OSM extract (tied to the Earth) is never moved, only its
distance from the polygons measured. Recordings are SYNTHETIC
(:mod:`citysim_twin.testing.real_layout`)."""

from __future__ import annotations

import json
import math
import shutil
import xml.etree.ElementTree as ET
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from test_real_folder_layout import _run

from citysim_twin.geo import GeorefFit
from citysim_twin.io.citysim import read_tracks
from citysim_twin.network.netxml import NetLane
from citysim_twin.network.reconstruction import replace_reconstruction
from citysim_twin.network.refine import map_shift, refine_strips
from citysim_twin.pipeline.build import georef_summary
from citysim_twin.pipeline.georef import georef_from_entry
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.real_layout import write_real_folder


@pytest.fixture(autouse=True)
def _own_cache(tmp_path, monkeypatch):
    monkeypatch.setenv("CITYSIM_TWIN_CACHE", str(tmp_path / "cache"))


def _nodes(path):
    root = ET.parse(path).getroot()
    return {n.get("id"): (float(n.get("lon")), float(n.get("lat"))) for n in root.iter("node")}


def _moved(georef, d_px_per_m=1.015, turn_deg=-1.5, shift=(3.1, -2.2)):
    """Another georeference of the same pixels: scale, bearing and position off the estimate."""
    tx, ty = georef.translation_m
    return replace(georef, ft_per_px=georef.ft_per_px / d_px_per_m,
                   rotation_rad=georef.rotation_rad + math.radians(turn_deg), scale=1.0002,
                   translation_m=(tx + shift[0], ty + shift[1]), approximate=False)


@pytest.mark.parametrize("site", ["intersection_a", "expressway_a"])
def test_replaced_reconstruction_keeps_every_node_on_its_pixel(tmp_path, site):
    scenario = load_scenario(site)
    source = scenario.resolve(scenario.section("build")["osm"])
    copy = tmp_path / "input.osm"
    shutil.copyfile(source, copy)
    drawn, target = scenario.georef, _moved(scenario.georef)
    facts = replace_reconstruction(copy, drawn, target, scenario.frame_size_px)
    before, after = _nodes(source), _nodes(copy)
    assert list(before) == list(after) and facts["nodes"] == len(before)
    lon0, lat0 = np.array(list(before.values())).T
    lon1, lat1 = np.array(list(after.values())).T
    px0 = np.array(drawn.site_to_px(*drawn.wgs84_to_site(lon0, lat0)))
    px1 = np.array(target.site_to_px(*target.wgs84_to_site(lon1, lat1)))
    assert np.abs(px1 - px0).max() < 1e-3  # [px]
    e0, n0 = target.wgs84_to_local(lon0, lat0)
    e1, n1 = target.wgs84_to_local(lon1, lat1)
    shift = np.hypot(e1 - e0, n1 - n0)
    assert facts["shift_max_m"] == pytest.approx(shift.max(), abs=1e-3) and shift.min() > 1.0
    assert 3.0 < facts["shift_in_frame_max_m"] < facts["shift_max_m"]
    ways0 = [ET.tostring(w) for w in ET.parse(source).getroot().iter("way")]
    ways1 = [ET.tostring(w) for w in ET.parse(copy).getroot().iter("way")]
    assert ways0 == ways1  # tags and topology untouched
    bounds = ET.parse(copy).getroot().find("bounds")
    assert float(bounds.get("minlat")) == pytest.approx(lat1.min(), abs=1e-9)
    assert float(bounds.get("maxlon")) == pytest.approx(lon1.max(), abs=1e-9)


def test_replacement_into_the_drawing_frame_moves_nothing(tmp_path):
    scenario = load_scenario("intersection_a")
    copy = tmp_path / "input.osm"
    shutil.copyfile(scenario.resolve(scenario.section("build")["osm"]), copy)
    before = _nodes(copy)
    facts = replace_reconstruction(copy, scenario.georef, scenario.georef,
                                   scenario.frame_size_px)
    assert facts["shift_max_m"] < 1e-3 and facts["shift_in_frame_max_m"] < 1e-9
    after = _nodes(copy)
    assert all(np.allclose(before[k], after[k], atol=1e-8, rtol=0) for k in before)


def _lanes_off(strips, georef, d):
    """A map whose lanes are the polygons' centre-lines displaced by ``d`` [m] (net frame)."""
    lanes = []
    for s in strips:
        x, y = georef.site_to_sumo(s.centre[:, 0], s.centre[:, 1])
        lanes.append(NetLane(f"e{s.index}_0", f"e{s.index}", 0, np.c_[x + d[0], y + d[1]],
                             float(np.median(s.widths)), 13.9))
    return SimpleNamespace(lanes=lanes)


@pytest.mark.parametrize("d", [(0.0, 0.0), (4.0, -2.5), (-3.5, 0.0), (0.0, 7.2), (-11.0, 9.0)])
def test_map_shift_finds_a_displaced_map(d):
    """Whole carriageways decide: a map one lane width (3.5 m) across is not taken for a
    match with the neighbouring lane."""
    scenario = load_scenario("intersection_a")
    strips = refine_strips(scenario, scenario.section("build"))
    georef = scenario.georef.with_net_offset((400.0, 430.0))
    shift = map_shift(strips, _lanes_off(strips, georef, d), georef)
    assert shift["shift_m"] == pytest.approx([-d[0], -d[1]], abs=0.3)
    assert shift["covered_moved"] > 0.8
    if d != (0.0, 0.0):
        assert shift["covered_as_is"] < shift["covered_moved"] - 0.05


def test_map_shift_of_a_map_out_of_reach_finds_none():
    scenario = load_scenario("intersection_a")
    strips = refine_strips(scenario, scenario.section("build"))
    georef = scenario.georef.with_net_offset((400.0, 430.0))
    shift = map_shift(strips, _lanes_off(strips, georef, (60.0, -45.0)), georef)
    assert shift["distance_m"] is None and shift["shift_m"] is None
    assert shift["covered_as_is"] <= shift["covered_moved"] < 0.3
    empty = map_shift(strips, SimpleNamespace(lanes=[]), georef)
    assert empty["distance_m"] is None and empty["covered_moved"] == 0.0


def _build_and_replay(capsys, folder, out):
    """``build --data`` then ``replay --mode exact`` of ``folder``: (build, replay) reports."""
    site = out / "intersection_a"
    code, printed = _run(capsys, "build", "intersection_a", "--data", str(folder.root), "--out",
                         str(out))
    assert code == 0
    build = json.loads((site / "build_report.json").read_text())
    replaced = build["georeference"]["map"]["replaced"]
    assert ("reconstruction re-placed, moved up to" in printed.out) == replaced
    code, _ = _run(capsys, "replay", "intersection_a", "--data", str(folder.root), "--mode",
                   "exact", "--out", str(out))
    assert code in (0, 1)  # 1: a fidelity target missed (the kinematic paths are not SUMO's)
    return build, json.loads((site / "replay_report.json").read_text())


@pytest.mark.slow  # two builds and two replays, ~25 s
def test_fitted_latlon_gives_the_network_of_the_copy_without(tmp_path, capsys):
    """The same vehicles with Lat/Lon ~6 m off the estimate (fitted georeference) and without
    (estimate): the same lanes matched and exact-replay lane agreement (was 0.83 / 0.68 against
    1.00 / 0.87 when the reconstruction stayed where the estimate put it)."""
    fitted = write_real_folder(tmp_path / "latlon", segments=1, seconds=6, seed=3)
    plain = write_real_folder(tmp_path / "plain", segments=1, seconds=6, seed=3, px_per_m=23.4,
                              latlon=False)
    b1, r1 = _build_and_replay(capsys, fitted, tmp_path / "out1")
    b0, r0 = _build_and_replay(capsys, plain, tmp_path / "out0")
    geo1, geo0 = b1["georeference"], b0["georeference"]
    assert geo1["source"] == "fitted" and geo1["wgs84_fit"]["max_m"] < 0.01
    assert geo1["map"]["kind"] == "reconstruction" and geo1["map"]["replaced"] is True
    assert 3.0 < geo1["map"]["shift_in_frame_max_m"] < geo1["map"]["shift_max_m"] < 30.0
    assert geo1["map"]["shift_in_frame_max_m"] == pytest.approx(
        r1["georeference"]["scenario_difference_m"], abs=0.01)  # as the replay measures it
    assert geo0["source"] == "scenario estimate" and geo0["map"]["replaced"] is False
    assert r1["georeference"]["network_frame"] == "fitted"
    assert r1["matching"]["vehicles"] == r0["matching"]["vehicles"]
    assert b0["lanes_matched_fraction"] > 0.95
    assert abs(b1["lanes_matched_fraction"] - b0["lanes_matched_fraction"]) <= 0.01
    assert abs(r1["lane_agreement"] - r0["lane_agreement"]) <= 0.01


def test_a_users_osm_extract_is_never_moved(tmp_path, capsys, caplog):
    """An extract given with --osm stays where its lat/lon say, in a fitted frame too; the
    ~6 m between it and the polygons in that frame is measured and warned about."""
    scenario = load_scenario("intersection_a")
    extract = tmp_path / "extract.osm"  # the reconstruction's bytes, but given as a user's map
    shutil.copyfile(scenario.resolve(scenario.section("build")["osm"]), extract)
    fitted = write_real_folder(tmp_path / "latlon", segments=1, seconds=6, seed=3)
    out = tmp_path / "out"
    with caplog.at_level("WARNING"):
        code, printed = _run(capsys, "build", "intersection_a", "--data", str(fitted.root),
                             "--osm", str(extract), "--out", str(out))
    assert code == 0
    assert "fitted (WGS84 fit residual max 0.00" in printed.out
    assert "OSM extract not moved, lane polygons 3." in printed.out
    report = json.loads((out / "intersection_a/build_report.json").read_text())
    geo = report["georeference"]
    assert geo["source"] == "fitted" and report["reconstruction"] is False
    assert geo["map"]["kind"] == "osm extract" and geo["map"]["replaced"] is False
    _, read = read_tracks(fitted.root, scenario)  # the fitted georeference the build used
    anchor = scenario.section("georeference")["anchor_px"]
    at = [np.array(g.site_to_local(*g.px_to_site(*anchor))) for g in (read.georef, scenario.georef)]
    assert np.hypot(*(at[0] - at[1])) > 3.0  # the fixture's origin is ~3.9 m off the estimate's
    assert geo["map"]["polygon_shift"]["shift_m"] == pytest.approx(at[0] - at[1], abs=0.5)
    assert "either the map or the georeference is off" in caplog.text
    net = ET.parse(out / "intersection_a/intersection_a.net.xml").getroot()
    offset = [float(v) for v in net.find("location").get("netOffset").split(",")]
    nodes = _nodes(extract)
    ends = [j for j in net.iter("junction") if j.get("type") == "dead_end" and j.get("id") in nodes]
    assert len(ends) >= 4
    for j in ends:  # the map's far ends, where no polygon is: exactly where the extract says
        e, n = float(j.get("x")) - offset[0], float(j.get("y")) - offset[1]
        want = scenario.georef.wgs84_to_local(*nodes[j.get("id")])
        assert math.hypot(e - float(want[0]), n - float(want[1])) < 0.05, j.get("id")


def test_a_reports_georeference_entry_gives_the_georeference_back():
    scenario = load_scenario("intersection_a")
    fit = GeorefFit(12, 0.003, 0.01)
    georef = replace(_moved(scenario.georef), fit=fit, net_offset=(399.0, 433.12))
    back = georef_from_entry(json.loads(json.dumps(georef.describe())))
    assert back.fit == fit and back.approximate is False and back.net_offset == georef.net_offset
    X, Y = np.array([0.0, 3840.0, 1950.0]), np.array([0.0, 2160.0, 1150.0])
    assert np.allclose(back.site_to_sumo(*back.px_to_site(X, Y)),
                       georef.site_to_sumo(*georef.px_to_site(X, Y)), atol=1e-9, rtol=0)


def test_export_uses_the_georeference_the_network_was_built_in(tmp_path, capsys):
    """``export`` after ``build --data`` (fitted frame): the export is of that build, in its
    georeference — ``--network`` of the build folder does not rebuild it in the estimate."""
    fitted = write_real_folder(tmp_path / "latlon", segments=1, seconds=4, seed=3)
    out = tmp_path / "out"
    code, _ = _run(capsys, "build", "intersection_a", "--data", str(fitted.root), "--out", str(out))
    assert code == 0
    site = out / "intersection_a"
    build = json.loads((site / "build_report.json").read_text())["georeference"]
    code, _ = _run(capsys, "export", "intersection_a", "--network", str(site), "--format",
                   "xodr", "--out", str(tmp_path / "export"))
    assert code == 0
    entry = json.loads((tmp_path / "export/intersection_a/export_report.json").read_text())[
        "georeference"]
    assert entry["source"] == "fitted" and entry["network_frame"] == "fitted"
    assert entry["translation_m"] == pytest.approx(build["translation_m"], abs=1e-9)
    assert entry["net_offset"] == pytest.approx(build["net_offset"], abs=1e-9)
    code, _ = _run(capsys, "export", "intersection_a", "--format", "xodr", "--out", str(out))
    assert code == 0
    entry = json.loads((site / "export_report.json").read_text())["georeference"]
    assert entry["source"] == "fitted"
    assert entry["translation_m"] == pytest.approx(build["translation_m"], abs=1e-9)
    after = json.loads((site / "build_report.json").read_text())["georeference"]
    assert after == build  # the user's build is still the one in the fitted frame


def test_build_summary_line_names_the_georeference_and_the_map():
    geo = {"source": "fitted", "wgs84_fit": {"points": 9, "rms_m": 0.001, "max_m": 0.0042}}
    shift = {"distance_m": None, "search_m": 20.0}
    assert georef_summary({"georeference": geo | {"map": {
        "kind": "osm extract", "replaced": False, "polygon_shift": shift}}}) == (
        "fitted (WGS84 fit residual max 0.004 m); OSM extract not moved, its lanes miss the "
        "lane polygons (within 20 m)")
    assert georef_summary({"georeference": {"source": "scenario estimate", "map": {
        "kind": "reconstruction", "replaced": False}}}) == (
        "scenario estimate; reconstruction where it was drawn")
    assert georef_summary({"site": "x"}) is None
