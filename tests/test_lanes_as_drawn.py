"""Lanes as drawn: a measured polygon wider than ~1.6 lane widths becomes as many SUMO lanes as its
width (and, on real data, the vehicles in it) support; right-turn channels become edges.

The split rule is tested on polygons built here (odd widths, a curved band, a taper, vehicles
spread over two lanes of unequal width); the built nets of Expressway A (two-lane ramps) and
Intersection A (channels 35-38) are read back with sumolib.
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from shapely import contains_xy
from shapely.geometry import Polygon

from citysim_twin.network import build_site
from citysim_twin.network.lane_counts import (
    MIN_SUPPORT_TRACKS,
    decide_lane_count,
    lane_borders,
    lanes_for_width,
    lateral_modes,
    reference_lane_width,
    split_strip,
)
from citysim_twin.network.refine import LaneEvidence, lateral_offsets
from citysim_twin.network.strips import SUB_LANE_STRIDE, lane_strip
from citysim_twin.scenario import load_scenario

LANE_W = 3.5


def rect(length: float, width: float, y0: float = 0.0) -> np.ndarray:
    return np.array([[0, y0], [length, y0], [length, y0 + width], [0, y0 + width]], float)


def band(r_in: float, r_out: float, a0: float = 0.0, a1: float = math.pi / 2) -> np.ndarray:
    a = np.linspace(a0, a1, 60)
    outer = np.c_[r_out * np.cos(a), r_out * np.sin(a)]
    inner = np.c_[r_in * np.cos(a[::-1]), r_in * np.sin(a[::-1])]
    return np.vstack([outer, inner])


def taper(length: float, w0: float, w1: float) -> np.ndarray:
    """Right border straight at y = 0, left border widening linearly from w0 to w1."""
    return np.array([[0, 0], [length, 0], [length, w1], [0, w0]], float)


@pytest.mark.parametrize(("width", "lanes"), [(3.3, 1), (5.4, 1), (5.8, 2), (7.37, 2),
                                              (9.05, 2), (9.3, 3), (13.9, 4)])
def test_lane_count_follows_the_width_in_lane_widths(width, lanes):
    # 1 lane below 1.6 lane widths, one more lane per further lane width
    s = lane_strip(0, rect(80.0, width))
    assert s.width == pytest.approx(width, abs=0.02)
    d = decide_lane_count(s, LANE_W)
    assert d.lanes == lanes
    assert d.support == "width"
    assert sum(d.widths) == pytest.approx(width, abs=0.05)
    assert d.widths == pytest.approx([width / lanes] * lanes, abs=0.03)  # evenly without evidence
    assert f"{lanes} lane" in d.reason


def test_site_lane_width_is_the_median_single_lane_polygon():
    strips = [lane_strip(i, rect(60.0, w, 10.0 * i)) for i, w in enumerate((3.2, 3.6, 3.7, 8.0))]
    assert reference_lane_width(strips) == pytest.approx(3.6, abs=0.02)
    assert reference_lane_width(strips[3:]) == 3.5  # too few single lanes: nominal


def test_straight_two_lane_polygon_splits_into_two_lane_strips():
    s = lane_strip(7, rect(100.0, 7.3))
    d = decide_lane_count(s, LANE_W)
    right, left = split_strip(s, d, np.array([1.0, 0.0]), LANE_W)
    assert (right.index, left.index) == (7, 7 + SUB_LANE_STRIDE)
    assert (right.polygon, left.polygon, left.sub_lane) == (7, 7, 1)
    # travelling +x, the right lane is the one at small y
    assert np.allclose(right.centre[:, 1], 7.3 / 4, atol=0.02)
    assert np.allclose(left.centre[:, 1], 3 * 7.3 / 4, atol=0.02)
    assert np.allclose(right.widths, 3.65, atol=0.02) and np.allclose(left.widths, 3.65, atol=0.02)
    # the other way round the lanes swap sides
    right_w, _ = split_strip(s, d, np.array([-1.0, 0.0]), LANE_W)
    assert np.allclose(right_w.centre[:, 1], 3 * 7.3 / 4, atol=0.02)


def test_curved_band_lanes_follow_the_curve():
    s = lane_strip(3, band(40.0, 47.4))
    d = decide_lane_count(s, LANE_W)
    assert d.lanes == 2
    lanes = split_strip(s, d, s.axis, LANE_W)
    radii = [np.hypot(ln.centre[:, 0], ln.centre[:, 1]) for ln in lanes]
    # each lane keeps its own radius along the whole quarter circle (widths measured across it)
    assert sorted(float(np.median(r)) for r in radii) == pytest.approx([41.85, 45.55], abs=0.1)
    for r, ln in zip(radii, lanes, strict=True):
        assert np.ptp(r) < 0.3
        assert np.allclose(ln.widths, 3.7, atol=0.15)


def test_tapered_polygon_has_its_second_lane_only_where_it_is_wide_enough():
    s = lane_strip(2, taper(60.0, 3.4, 8.0))
    d = decide_lane_count(s, LANE_W)
    assert d.lanes == 2  # median width ~5.7 m = 1.63 lane widths
    lane0, lane1 = split_strip(s, d, np.array([1.0, 0.0]), LANE_W)
    assert len(lane0.centre) == len(s.centre)  # lane 0 runs the whole polygon
    start = float(lane1.centre[0, 0])
    # the left lane appears where the width reaches 1.6 lane widths: x = (5.6 - 3.4) / 4.6 * 60
    assert start == pytest.approx((1.6 * LANE_W - 3.4) / 4.6 * 60.0, abs=2.5)
    narrow = lane0.centre[:, 0] < start - 1.0
    wide = ~narrow
    full = np.interp(lane0.centre[:, 0], s.centre[:, 0], s.widths)
    assert np.allclose(lane0.widths[narrow], full[narrow], atol=0.05)  # one lane: all of it
    assert np.allclose(lane0.widths[wide], full[wide] / 2, atol=0.1)
    assert np.allclose(lane1.widths, np.interp(lane1.centre[:, 0], s.centre[:, 0], s.widths) / 2,
                       atol=0.1)
    assert np.all(lanes_for_width(s.widths[:3], LANE_W) == 1)


def test_lane_borders_put_each_lane_centre_on_its_mode():
    assert lane_borders([1.25, 4.375], 6.25) == pytest.approx([0.0, 0.4, 1.0])
    assert lane_borders([1.8, 5.4, 9.0], 10.8) == pytest.approx([0, 1 / 3, 2 / 3, 1])
    assert lane_borders([3.0, 3.1], 6.0) is None  # not two lanes


def _vehicles(rng, centres, spreads, n, length=60.0, width=6.25):
    """Tracks along +x in a rectangle [0, length] x [0, width], one lateral position each."""
    rows = []
    for k in range(n):
        j = k % len(centres)
        y = float(np.clip(rng.normal(centres[j], spreads[j]), 0.2, width - 0.2))
        for x in np.arange(1.0, length - 1.0, 2.0):
            rows.append((k, x, y + rng.normal(0, 0.05)))
    return pd.DataFrame(rows, columns=["track_id", "x", "y"])


def test_two_lateral_modes_give_two_lanes_of_unequal_width():
    # the lab's base map draws the Expressway A ramps as 2.5 m + 3.75 m lanes
    rng = np.random.default_rng(5)
    s = lane_strip(0, rect(60.0, 6.25))
    tracks = _vehicles(rng, [1.25, 4.375], [0.25, 0.3], 40)
    evidence = LaneEvidence(tracks, "constructed", synthetic=False)
    direction = np.array([1.0, 0.0])
    offsets, n = lateral_offsets(s, direction, LANE_W, 2, evidence)
    assert n == 40
    modes = lateral_modes(offsets, 6.25)
    assert len(modes) == 2 and modes == pytest.approx([1.25, 4.375], abs=0.3)
    d = decide_lane_count(s, LANE_W, offsets, n, "constructed", evidence=True)
    assert d.lanes == 2 and d.support == "width and trajectories"
    assert d.widths == pytest.approx([2.5, 3.75], abs=0.3)
    assert d.trajectories["used"] and d.trajectories["modes"] == 2
    lane0, lane1 = split_strip(s, d, direction, LANE_W)
    assert np.median(lane0.widths) == pytest.approx(d.widths[0], abs=0.05)
    assert np.median(lane1.centre[:, 1]) == pytest.approx(d.widths[0] + d.widths[1] / 2, abs=0.1)


def test_one_mode_in_a_wide_polygon_keeps_one_lane_on_real_data_only():
    rng = np.random.default_rng(8)
    s = lane_strip(0, rect(60.0, 7.0))
    tracks = _vehicles(rng, [3.5], [0.4], 30, width=7.0)
    offsets, n = lateral_offsets(s, np.array([1.0, 0.0]), LANE_W, 2,
                                 LaneEvidence(tracks, "real", synthetic=False))
    real = decide_lane_count(s, LANE_W, offsets, n, "real", evidence=True)
    assert (real.lanes, real.support) == (1, "trajectories")
    # the same spread in a SYNTHETIC recording is reported, not used: the width decides
    synth = decide_lane_count(s, LANE_W, offsets, n, "synthetic", evidence=False)
    assert synth.lanes == 2 and synth.support == "width"
    assert synth.trajectories["used"] is False and "SYNTHETIC" in synth.trajectories["why_not_used"]
    # too few vehicles: reported, not used
    few = decide_lane_count(s, LANE_W, offsets[:MIN_SUPPORT_TRACKS - 1], MIN_SUPPORT_TRACKS - 1,
                            "real", evidence=True)
    assert few.lanes == 2 and few.trajectories["used"] is False


def _resampled(shape: np.ndarray, step: float = 1.0) -> np.ndarray:
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(shape, axis=0), axis=1))])
    s = np.arange(0.0, cum[-1], step)
    return np.c_[np.interp(s, cum, shape[:, 0]), np.interp(s, cum, shape[:, 1])]


# ---- built nets -------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def expressway(tmp_path_factory):
    return build_site(load_scenario("expressway_a"), tmp_path_factory.mktemp("ea") / "ea")


@pytest.fixture(scope="module")
def intersection(tmp_path_factory):
    return build_site(load_scenario("intersection_a"), tmp_path_factory.mktemp("ia") / "ia")


def _targets_hold(report):
    assert report["lanes_matched_fraction"] >= 0.95
    assert report["lane_offset_mean_m"] <= 0.3 and report["lane_offset_p95_m"] <= 0.75
    assert report["width_error_mean_m"] <= 0.3


@pytest.mark.slow
def test_expressway_ramps_are_two_lanes_each_with_its_own_width(expressway):
    import sumolib

    r = expressway.report
    _targets_hold(r)
    decisions = {d["polygon"]: d for d in r["lane_count_decisions"]}
    assert sorted(decisions) == list(range(12))
    assert {p for p, d in decisions.items() if d["lanes"] == 2} == {0, 2, 9, 11}  # the ramps
    assert all(decisions[p]["lanes"] == 1 for p in (1, 3, 4, 5, 6, 7, 8, 10))
    for d in decisions.values():
        assert {"polygon", "width_m", "lanes", "widths", "reason", "support"} <= set(d)
        assert len(d["widths"]) == d["lanes"]
    # the bundled recording is synthetic: looked at, reported, not used
    assert decisions[2]["support"] == "width"
    assert decisions[2]["trajectories"]["used"] is False
    net = sumolib.net.readNet(str(expressway.net_file))
    after = [e["after"] for e in r["lanes"]]
    for ramp in (0, 2, 9, 11):
        lane0 = next(a for a in after if a["polygon"] == ramp and "sub_lane" not in a)
        lane1 = next(a for a in after if a["polygon"] == ramp and a.get("sub_lane") == 1)
        assert lane0["matched"] and lane1["matched"]
        edges = {ln.rsplit("_", 1)[0] for ln in lane1["sumo_lanes"]}
        for edge_id in edges:
            edge = net.getEdge(edge_id)
            assert edge.getLaneNumber() == 2
            widths = [ln.getWidth() for ln in edge.getLanes()]
            assert all(3.0 <= w <= 5.5 for w in widths)
            # lane 1 of the polygon is SUMO lane 1 (left), lane 0 is SUMO lane 0
            assert f"{edge_id}_1" in lane1["sumo_lanes"] and f"{edge_id}_0" in lane0["sumo_lanes"]
    assert r["seconds"] <= 30


@pytest.mark.slow
def test_intersection_right_turn_channels_are_edges_with_connections(intersection):
    import sumolib

    r = intersection.report
    _targets_hold(r)
    assert r["signal_mismatch_steps"] == 0
    channels = {c["polygon"]: c for c in r["right_turn_channels"]}
    assert sorted(channels) == [35, 36, 37, 38]
    decisions = {d["polygon"]: d for d in r["lane_count_decisions"]}
    assert sorted(decisions) == list(range(39))
    net = sumolib.net.readNet(str(intersection.net_file), withInternal=False)
    scenario = load_scenario("intersection_a")
    georef = intersection.georef
    from citysim_twin.io.lanes import site_lane_polygons

    polygons = site_lane_polygons(scenario)

    def in_net(polygon_px) -> Polygon:
        px = np.asarray(polygon_px, float).reshape(-1, 2)
        x, y = georef.site_to_sumo(*georef.px_to_site(px[:, 0], px[:, 1]))
        return Polygon(np.c_[x, y]).buffer(0)

    tls_junction = net.getTrafficLights()[0]
    tls_from = {c[0].getEdge().getID() for c in tls_junction.getConnections()}
    for p, ch in channels.items():
        assert decisions[p]["lanes"] == 1 and "right-turn channel" in decisions[p]["reason"]
        edge = net.getEdge(ch["edge"])
        assert edge.getLaneNumber() == 1
        # from the approach edge into the channel, out of the channel onto the exit edge
        approach, exit_ = net.getEdge(ch["from_edge"]), net.getEdge(ch["to_edge"])
        assert [e.getID() for e in edge.getIncoming()] == [approach.getID()]
        assert [e.getID() for e in edge.getOutgoing()] == [exit_.getID()]
        into = approach.getOutgoing()[edge]
        assert [(c.getFromLane().getIndex(), c.getToLane().getIndex()) for c in into] == [(0, 0)]
        # the channel's approach lane turns nowhere else; the junction keeps no right turn there
        lane0 = approach.getLanes()[ch["from_lane"]]
        assert [c.getTo().getID() for c in lane0.getOutgoing()] == [edge.getID()]
        assert edge.getID() not in tls_from and approach.getID() not in tls_from
        # off the approach and exit lane polygons, the channel runs inside its own polygon
        shape = _resampled(np.array(edge.getLanes()[0].getShape()))
        on_lanes = np.any([contains_xy(in_net(polygons[k]), shape[:, 0], shape[:, 1])
                           for k in range(35)], axis=0)
        rest = shape[~on_lanes]
        assert len(rest) >= 15  # most of the corner
        inside = contains_xy(in_net(polygons[p]).buffer(1.5), rest[:, 0], rest[:, 1])
        assert inside.mean() >= 0.9, (p, inside.mean())
        assert 3.0 <= edge.getLanes()[0].getWidth() <= 4.2
    # no right turns left in the signalised junction, every movement still driven
    turns = [k.getDirection() for lane_in, lane_out, _ in tls_junction.getConnections()
             for k in lane_in.getOutgoing() if k.getToLane() == lane_out]
    assert len(turns) == len(tls_junction.getConnections()) == r["signal_mapping"]["links"]
    assert not {"r", "R"} & set(turns) and {"s", "l"} <= set(turns)
    assert len(r["signal_mapping"]["movements"]) == 8


def _ramp_vehicles(scenario, fractions: dict[int, tuple[float, ...]], per_polygon: int = 24):
    """Constructed tracks along ramp polygons, each vehicle at one fraction of the local width
    (across the polygon's left normal, with 3 % noise), as a real recording would show them."""
    from citysim_twin.io.lanes import site_lane_polygons
    from citysim_twin.network.strips import strips_from_pixels

    strips = {s.index: s for s in strips_from_pixels(site_lane_polygons(scenario),
                                                       scenario.georef, sorted(fractions))}
    rng = np.random.default_rng(3)
    rows, tid = [], 0
    for p, fracs in sorted(fractions.items()):
        s = strips[p]
        t = np.gradient(s.centre, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        left = np.c_[-t[:, 1], t[:, 0]]
        for k in range(per_polygon):
            f = fracs[k % len(fracs)] + rng.normal(0, 0.03)
            rows += [(tid, x, y) for x, y in s.centre + ((f - 0.5) * s.widths)[:, None] * left]
            tid += 1
    return LaneEvidence(pd.DataFrame(rows, columns=["track_id", "x", "y"]), "constructed", False)


@pytest.mark.slow
def test_a_real_recording_decides_the_ramp_lanes_and_their_widths(tmp_path):
    import sumolib

    scenario = load_scenario("expressway_a")
    # ramp 2 and 9: two lanes, vehicles at 20 % and 70 % of the width (lanes 40 % + 60 %);
    # ramp 0: every vehicle in the middle (one lane, though the polygon is two lanes wide)
    evidence = _ramp_vehicles(scenario, {2: (0.2, 0.7), 9: (0.2, 0.7), 0: (0.5,)})
    built = build_site(scenario, tmp_path / "ea", lane_evidence=evidence)
    r = built.report
    _targets_hold(r)
    d = {x["polygon"]: x for x in r["lane_count_decisions"]}
    assert (d[0]["lanes"], d[0]["support"]) == (1, "trajectories")
    assert d[11]["support"] == "width" and d[11]["trajectories"] is None  # no vehicle in it
    net = sumolib.net.readNet(str(built.net_file))
    after = [e["after"] for e in r["lanes"]]
    for p in (2, 9):
        assert (d[p]["lanes"], d[p]["support"]) == (2, "width and trajectories")
        assert d[p]["trajectories"]["used"] and d[p]["trajectories"]["vehicles"] == 24
        narrow, wide = sorted(d[p]["widths"])
        assert narrow / (narrow + wide) == pytest.approx(0.4, abs=0.05)
        lane1 = next(a for a in after if a["polygon"] == p and a.get("sub_lane") == 1)
        for edge_id in {ln.rsplit("_", 1)[0] for ln in lane1["sumo_lanes"]}:
            widths = sorted(ln.getWidth() for ln in net.getEdge(edge_id).getLanes())
            assert widths[0] / sum(widths) == pytest.approx(0.4, abs=0.07), edge_id
    # ramp 0 is one lane where its polygon is (the map's second lane stays beyond it)
    lane0 = next(a for a in after if a["polygon"] == 0)
    assert not any(a["polygon"] == 0 and a.get("sub_lane") for a in after)
    inside = [ln for ln in lane0["sumo_lanes"] if ".p" in ln]
    assert inside and all(net.getLane(ln).getEdge().getLaneNumber() == 1 for ln in inside)


@pytest.mark.slow
def test_a_map_with_one_lane_ramps_gets_two_where_the_polygons_are_two_lanes_wide(tmp_path):
    import sumolib

    from citysim_twin.paths import networks_dir

    # the reconstruction with every ramp tagged lanes=1, as a plain OSM extract might map them
    text = (networks_dir() / "expressway_a" / "expressway_a.reconstruction.osm").read_text()
    assert text.count('<tag k="lanes" v="2"/>') == 4
    osm = tmp_path / "one_lane_ramps.osm"
    osm.write_text(text.replace('<tag k="lanes" v="2"/>', '<tag k="lanes" v="1"/>'))
    built = build_site(load_scenario("expressway_a"), tmp_path / "ea", osm=osm)
    r = built.report
    _targets_hold(r)
    changes = r["lane_patch"]["lane_count_changes"]
    # only the four ramp edges change (the main line keeps its count), each 1 -> 2 -> 1 lanes
    assert sorted(c["polygons"][0] for c in changes) == [0, 2, 9, 11]
    net = sumolib.net.readNet(str(built.net_file))
    for c in changes:
        assert (c["mapped_lanes"], c["measured_lanes"]) == (1, 2)
        assert [len(s["lanes"]) for s in c["pocket_splits"]] == [1, 2, 1]
        assert c["polygons"][1] == c["polygons"][0] + SUB_LANE_STRIDE
        two = net.getEdge(f"{c['edge']}.p1")
        assert two.getLaneNumber() == 2 and 25.0 < two.getLength() < 50.0
    assert sorted(e.getLaneNumber() for e in net.getEdges() if e.getLaneNumber() >= 3) == \
        [3, 3, 3, 3, 4, 4]  # main lines untouched: 3 lanes, 4 along each weave
