"""``build --from-tracks``: networks laid from lane polygons and the movements in the tracks.

Fast tests build a made-up crossroads and a made-up weaving section (their own frame, scale,
orientation and place; tracks drawn from closed-form paths with noise) with the real netconvert
and check the net against that geometry. Slow tests run the bundled sites' short SYNTHETIC
samples through ``build --from-tracks`` and replay (the exact-replay fidelity targets, and the
model-driven travel time against the OSM-based network's), and a site without any lane file
through build, replay, conflicts and calibrate on lanes inferred from its tracks.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from lxml import etree

from citysim_twin import pipeline
from citysim_twin.lane_inference.outputs import write_npy
from citysim_twin.network import build_site
from citysim_twin.network.netxml import read_net
from citysim_twin.network.polygon_net import carriageway_groups, make_chain
from citysim_twin.network.strips import lane_strip
from citysim_twin.network.track_net import (
    Movement,
    TrackNetwork,
    junction_stubs,
    lane_directions,
    lane_pairs,
    observed_movements,
    splitting_stubs,
)
from citysim_twin.scenario import load_scenario

SCALE = 10.0  # px per m of the made-up sites
LANE_W = 3.5  # [m]
ROOT = Path(__file__).resolve().parents[1]


# ---- helpers -------------------------------------------------------------------------------
def _scenario(tmp: Path, name: str, kind: str, polygons_px: list[np.ndarray], size=(2000, 2000),
              bearing: float = 25.0) -> Path:
    """A scenario file for a made-up site: its own frame, scale, place and orientation."""
    lanes = write_npy(tmp / f"{name}.lanes.npy", [np.round(p).astype(np.int32).reshape(-1, 1, 2)
                                                  for p in polygons_px])
    text = f"""
[site]
name = "{name}"
paper_name = "made-up {kind}"
repo_name = "{name}"
kind = "{kind}"
signalized = false

[data]
folder_names = ["{name}"]

[frame]
width_px = {size[0]}
height_px = {size[1]}
fps = 10

[scale]
px_per_m = {SCALE}
known = true

[lanes]
file = "{lanes.name}"
count = {len(polygons_px)}

[georeference]
approximate = true
origin_lat = -33.87
origin_lon = 151.21
anchor_px = [{size[0] / 2}, {size[1] / 2}]
image_x_bearing_deg = {bearing}
note = "made-up test site"

[build]
"""
    path = tmp / f"{name}.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _rect(x0, y0, x1, y1) -> np.ndarray:
    """Axis-aligned rectangle (site metres, y up) as a pixel polygon (y down)."""
    pts = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)
    return np.c_[pts[:, 0] * SCALE, -pts[:, 1] * SCALE]


def _tracks(paths: list[np.ndarray], *, noise: float = 0.1, seed: int = 1,
            step_m: float = 1.2) -> pd.DataFrame:
    """Canonical track rows along site-metre polylines: one vehicle per path, points every
    ``step_m`` (10 fps at 12 m/s), position noise ``noise`` [m]."""
    rng = np.random.default_rng(seed)
    rows = []
    for vid, path in enumerate(paths):
        seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
        cum = np.r_[0.0, np.cumsum(seg)]
        at = np.arange(0.0, cum[-1], step_m)
        x = np.interp(at, cum, path[:, 0])
        y = np.interp(at, cum, path[:, 1])
        h = np.arctan2(np.gradient(y), np.gradient(x))
        x = x + rng.normal(0, noise, len(x))
        y = y + rng.normal(0, noise, len(y))
        rows.append(pd.DataFrame({"segment": 0, "track_id": vid, "frame": np.arange(len(x)),
                                  "t": np.arange(len(x)) / 10.0, "x": x, "y": y, "heading": h,
                                  "speed": 12.0}))
    return pd.concat(rows, ignore_index=True)


# ---- made-up crossroads --------------------------------------------------------------------
HALF = 12.0   # half the junction box [m]: two lanes each way
LEG = 70.0    # lane polygons run from the box edge this far out [m]
CENTRE = np.array([100.0, -100.0])  # site metres of the frame centre (2000 px / 10, y up = -Y)


def _crossroads(gaps: dict | None = None, legs=range(4)):
    """Polygons (px) and lane centre-lines of a 4-leg junction, two lanes each way, right-hand
    traffic; legs rotated by 0/90/180/270 degrees around the frame centre. Returns polygons,
    {(leg, "in"/"out", k): (start, end)} centre-line ends [m] (k = 0 rightmost). ``gaps``:
    {(leg, "in"/"out", k): (gap, length)} [m] polygons that begin ``gap`` away from the box and
    are ``length`` long (default 0 and :data:`LEG`; the lanes themselves still reach the box);
    ``legs``: those laid (of 0-3)."""
    polygons, lanes = [], {}
    for leg in legs:
        rot = leg * math.pi / 2
        r = np.array([[math.cos(rot), -math.sin(rot)], [math.sin(rot), math.cos(rot)]])
        # leg pointing to +x before rotation: "in" travels -x at y = +offset... right-hand:
        # vehicles going -x (towards the centre) keep right = +y side
        for direction, sign in (("in", +1.0), ("out", -1.0)):
            for k in range(2):
                lat = sign * (k + 0.5) * LANE_W
                a = np.array([HALF + LEG, lat])
                b = np.array([HALF, lat])
                start, end = (a, b) if direction == "in" else (b, a)
                gap, length = (gaps or {}).get((leg, direction, k), (0.0, LEG))
                near, far = HALF + gap, HALF + gap + length
                corners = np.array([[near, lat - LANE_W / 2], [far, lat - LANE_W / 2],
                                    [far, lat + LANE_W / 2], [near, lat + LANE_W / 2]])
                site = corners @ r.T + CENTRE
                polygons.append(np.c_[site[:, 0] * SCALE, -site[:, 1] * SCALE])
                lanes[(leg, direction, k)] = (start @ r.T + CENTRE, end @ r.T + CENTRE)
    return polygons, lanes


def _crossroads_paths(lanes) -> tuple[list[np.ndarray], dict]:
    """Vehicle paths (three each) from every leg: through on both lanes, left from the inner
    lane, right from the outer one; turns are quadratic Bézier curves between the lane ends
    with the control point where the two lanes' lines cross. Returns paths and
    {(leg, turn): the turning vehicles' path}."""
    paths, truth = [], {}
    for leg in range(4):
        # right-hand traffic: coming in along -x (leg 0), right is +y = the leg rotated +90°
        moves = {"through": [((leg, 0), ((leg + 2) % 4, 0)), ((leg, 1), ((leg + 2) % 4, 1))],
                 "left": [((leg, 1), ((leg + 3) % 4, 1))],
                 "right": [((leg, 0), ((leg + 1) % 4, 0))]}
        for turn, pairs in moves.items():
            for (la, ka), (lb, kb) in pairs:
                if (la, "in", ka) not in lanes or (lb, "out", kb) not in lanes:
                    continue  # a leg not laid (a 3-leg junction)
                a0, a1 = lanes[(la, "in", ka)]
                b0, b1 = lanes[(lb, "out", kb)]
                if turn == "through":
                    mid = np.array([a1, b0])
                else:
                    u = (a1 - a0) / np.linalg.norm(a1 - a0)
                    v = (b1 - b0) / np.linalg.norm(b1 - b0)
                    s, _ = np.linalg.solve(np.array([[u[0], v[0]], [u[1], v[1]]]), b0 - a1)
                    corner = a1 + s * u
                    t = np.linspace(0.0, 1.0, 40)[:, None]
                    mid = (1 - t) ** 2 * a1 + 2 * (1 - t) * t * corner + t ** 2 * b0
                    truth[(la, turn)] = np.vstack([a0, mid, b1])
                paths += [np.vstack([a0, mid, b1])] * 3
    return paths, truth


def _distance_to(points: np.ndarray, line: np.ndarray) -> np.ndarray:
    """Distance [m] of each point to a polyline."""
    a, b = line[:-1], line[1:]
    ab = b - a
    t = np.clip(np.einsum("mkd,kd->mk", points[:, None] - a[None], ab) / (ab ** 2).sum(1), 0, 1)
    foot = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - foot, axis=2).min(axis=1)


@pytest.fixture(scope="module")
def crossroads(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cross")
    polygons, lanes = _crossroads()
    path = _scenario(tmp, "crossroads", "intersection", polygons)
    paths, truth = _crossroads_paths(lanes)
    tracks = _tracks(paths)
    scenario = load_scenario(path)
    network = TrackNetwork(tracks, lanes_source="lane file")
    built = build_site(network.scenario_for(scenario), tmp / "out", tracks=network)
    return built, truth, lanes


def test_crossroads_connects_every_movement_and_nothing_else(crossroads):
    built, _, _ = crossroads
    r = built.report
    assert r["lanes_source"] == "lane file"
    moves = r["movement_connections"]
    assert moves["observed"] == 16 and moves["made"] == 16 and moves["lane_pairs_made"] == 16
    assert moves["vehicles_observed"] == 48 and moves["missing"] == []
    assert r["edges"] == 8 and r["tls"] == 0
    assert r["from_tracks"]["sumo_lanes"] == 16
    assert set(r["from_tracks"]["lanes_per_edge"].values()) == {2}
    net = read_net(built.net_file)
    assert sorted(len(net.edge_lanes(e)) for e in net.edge_nodes) == [2] * 8
    widths = [ln.width for ln in net.lanes]
    assert np.allclose(widths, LANE_W, atol=0.15)
    root = etree.parse(str(built.net_file)).getroot()
    conns = [c for c in root.iter("connection") if not c.get("from").startswith(":")]
    assert len(conns) == 16  # no turnarounds, no guessed extras
    dirs = sorted(c.get("dir") for c in conns)
    assert dirs == ["l"] * 4 + ["r"] * 4 + ["s"] * 8


def test_crossroads_turns_follow_the_observed_paths(crossroads):
    """The internal lane of each turn lies on the curve the vehicles drove (within 0.5 m, with
    0.1 m position noise)."""
    built, truth, _ = crossroads
    net = read_net(built.net_file)
    g = built.georef
    root = etree.parse(str(built.net_file)).getroot()
    checked = 0
    for c in root.iter("connection"):
        if c.get("from").startswith(":") or c.get("dir") not in ("l", "r"):
            continue
        lane = next(ln for ln in net.internal_lanes if ln.id == c.get("via"))
        x, y = g.sumo_to_site(lane.shape[:, 0], lane.shape[:, 1])
        pts = np.c_[x, y]
        nearest = min(truth.values(), key=lambda curve: _distance_to(pts, curve).mean())
        assert _distance_to(pts, nearest).max() < 0.5
        checked += 1
    assert checked >= 8


def test_staggered_stop_lines_and_exit_lanes_connect_every_movement_lane_to_lane(tmp_path):
    """Lane polygons ending (approaches) or starting (departures) up to 13 m from the junction
    box, as stop lines are staggered and inferred lanes stop where queues stood, one of them a
    40 m pocket: every movement is still a connection of its own lanes, and each leg keeps
    both lanes up to the junction."""
    gaps = {(0, "in", 1): (10.0, 40.0), (0, "in", 0): (3.0, LEG - 3.0),
            (1, "in", 0): (9.0, LEG - 9.0), (1, "out", 1): (13.0, LEG - 13.0),
            (2, "out", 0): (8.0, LEG - 8.0), (2, "out", 1): (1.0, LEG - 1.0),
            (3, "in", 1): (12.0, LEG - 12.0), (3, "out", 0): (6.0, LEG - 6.0)}
    polygons, lanes = _crossroads(gaps)
    path = _scenario(tmp_path, "staggered", "intersection", polygons, bearing=-65.0)
    network = TrackNetwork(_tracks(_crossroads_paths(lanes)[0], seed=4), lanes_source="lane file")
    built = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network)
    moves = built.report["movement_connections"]
    assert moves["observed"] == moves["made"] == moves["lane_pairs_made"] == 16
    # every polygon on its own SUMO lane (the pocket left of the through lane included)
    assert built.report["lanes_matched_fraction"] == 1.0
    assert built.report["lane_offset_mean_m_before"] < 0.3
    net = read_net(built.net_file)
    assert sorted(len(net.edge_lanes(e)) for e in net.edge_nodes) == [1] + [2] * 8  # the pocket
    root = etree.parse(str(built.net_file)).getroot()
    conns = [c for c in root.iter("connection") if not c.get("from").startswith(":")]
    into: dict[tuple[str, str], set] = {}
    for c in conns:
        into.setdefault((c.get("from"), c.get("to")), set()).add((c.get("fromLane"),
                                                                  c.get("toLane")))
    # through the junction (<X>_in_k -> <X>_out_0) each lane keeps its lane: 0 -> 0, 1 -> 1
    through = [pairs for (frm, to), pairs in into.items()
               if "_in_" in frm and to == frm.split("_in_")[0] + "_out_0"]
    assert len(through) == 4 and all(p == {("0", "0"), ("1", "1")} for p in through)


def _assert_tee_of_two_lane_legs(built) -> None:
    """A T junction's build: six legs (in and out per arm) of two lanes each, its eight observed
    movements all connected lane to lane."""
    r = built.report
    assert len(r["from_tracks"]["legs"]) == 6
    moves = r["movement_connections"]
    assert moves["observed"] == moves["made"] == moves["lane_pairs_made"] == 8
    net = read_net(built.net_file)
    assert sorted(len(net.edge_lanes(e)) for e in net.edge_nodes) == [2] * 6


@pytest.mark.parametrize("lefthand", [False, True])
def test_three_leg_junction_with_staggered_lanes_connects_every_movement(tmp_path, lefthand):
    """A T junction (legs 0, 1, 3), stop lines and exit lanes staggered by up to 12 m; also
    mirrored (y → −y: left-hand traffic, the lanes and turns mirrored with it)."""
    gaps = {(0, "in", 0): (6.0, LEG - 6.0), (1, "out", 1): (12.0, LEG - 12.0),
            (3, "in", 1): (9.0, LEG - 9.0), (3, "out", 0): (4.0, LEG - 4.0)}
    polygons, lanes = _crossroads(gaps, legs=(0, 1, 3))
    paths = _crossroads_paths(lanes)[0]
    if lefthand:
        polygons = [np.c_[p[:, 0], -2 * CENTRE[1] * SCALE - p[:, 1]] for p in polygons]
        paths = [np.c_[p[:, 0], 2 * CENTRE[1] - p[:, 1]] for p in paths]
    path = _scenario(tmp_path, "tee", "intersection", polygons, bearing=140.0)
    network = TrackNetwork(_tracks(paths, seed=6), lanes_source="lane file")
    built = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network, driving_side="left" if lefthand else None)
    # leg 0: left and right; legs 1 and 3: through on both lanes and the turn into leg 0
    _assert_tee_of_two_lane_legs(built)


def test_a_major_road_drawn_through_the_junction_is_an_approach_and_a_departure(tmp_path):
    """A T junction whose major road's lanes are single polygons right across the box (as
    inference draws them where the major road's traffic does not stop): each direction is an
    approach into the junction and a departure out of it, every movement lane to lane."""
    lanes = _crossroads(legs=(0, 1, 2))[1]
    minor = _crossroads(legs=(1,))[0]
    x0, x1 = CENTRE[0] - HALF - LEG, CENTRE[0] + HALF + LEG
    major = [_rect(x0, CENTRE[1] + side * k * LANE_W, x1, CENTRE[1] + side * (k + 1) * LANE_W)
             for side in (1, -1) for k in range(2)]
    path = _scenario(tmp_path, "major", "intersection", major + minor, bearing=20.0)
    network = TrackNetwork(_tracks(_crossroads_paths(lanes)[0], seed=8), lanes_source="lane file")
    built = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network)
    # legs 0 and 2: through on both lanes and a turn into leg 1; leg 1: a turn each way
    _assert_tee_of_two_lane_legs(built)


def test_a_chain_is_laid_from_the_leftmost_lane_at_the_junction():
    """One long lane (the only through lane by length) and two shorter ones left of it that
    reach the junction (inferred lanes: the long one ran on with the traffic into the box):
    the chain's reference line is the left border of the leftmost of them, so SUMO lays the
    three lanes on the three polygons; the shorter ones start as lanes where they begin."""
    u = np.array([math.cos(0.4), math.sin(0.4)])
    left = np.array([-u[1], u[0]])
    def lane(k, a, b):
        c = np.array([a * u + (k + 0.5) * LANE_W * left, b * u + (k + 0.5) * LANE_W * left])
        return lane_strip(k, _band(np.linspace(c[0], c[1], 12))).oriented(u)
    strips = [lane(0, 0.0, 70.0), lane(1, 30.0, 60.0), lane(2, 32.0, 61.0)]
    chain = make_chain("in", strips, u, ramps_at_frame=False, keep_start=5.0, keep_end=15.0)
    across = [float((s.midpoint - chain.ref) @ chain.left) for s in strips]
    assert across[2] == pytest.approx(-LANE_W / 2, abs=0.2)
    assert across == sorted(across) and across[0] < 0  # lane 0 the farthest right of ref
    assert chain.end_lanes == (0, 1, 2) and chain.start_lanes == (0,)
    assert [n for _, n, _ in chain.events] == [1, 1] and chain.through == 1


def test_lane_directions_are_the_mean_heading():
    rng = np.random.default_rng(3)
    lane = np.r_[np.zeros(200, int), np.ones(200, int), np.full(10, 2), np.full(50, -1)]
    heading = np.r_[rng.normal(0.3, 0.05, 200), rng.normal(math.pi - 0.1, 0.05, 200),
                    np.zeros(10), np.zeros(50)]
    d = lane_directions(lane, heading, 3)
    assert set(d) == {0, 1}  # lane 2: too few rows
    assert math.atan2(d[0][1], d[0][0]) == pytest.approx(0.3, abs=0.02)
    assert math.atan2(d[1][1], d[1][0]) == pytest.approx(math.pi - 0.1, abs=0.02)


def test_movements_are_steps_between_carriageways_not_lane_changes():
    # polygons 0, 1 one carriageway (lane change 0 -> 1), polygon 2 another
    rows = []
    for vid, seq in enumerate([[0] * 20 + [1] * 20 + [-1] * 5 + [2] * 20, [0] * 30 + [2] * 30,
                               [1] * 40, [0] * 3 + [2] * 30]):
        n = len(seq)
        rows.append(pd.DataFrame({"segment": 0, "track_id": vid, "frame": np.arange(n),
                                  "x": np.arange(n, dtype=float), "y": 0.0, "lane": seq}))
    df = pd.concat(rows, ignore_index=True)
    ms = observed_movements(df, df["lane"].to_numpy(), {0: 0, 1: 0, 2: 1})
    assert [(m.entry, m.exit, m.count) for m in ms] == [(0, 2, 1), (1, 2, 1)]  # 3 rows: noise
    path = next(m for m in ms if m.entry == 1).path
    assert path[0, 0] < 39 and path[-1, 0] > 45  # from inside polygon 1 to inside polygon 2


def test_lane_pairs_keep_the_busiest_and_never_cross():
    def mv(n):
        return [Movement(0, 0, n, np.zeros((2, 2)))]

    pairs = {("A", 0, "B", 0): mv(10), ("A", 0, "B", 1): mv(2), ("A", 1, "B", 1): mv(8),
             ("A", 1, "B", 0): mv(3), ("A", 2, "B", 0): mv(1), ("A", 0, "C", 0): mv(4)}
    kept = lane_pairs(pairs)
    # A2->B0 would cross A1->B1 (busier): dropped; A0->C0 another edge: kept
    assert list(kept) == [("A", 0, "B", 0), ("A", 0, "C", 0), ("A", 1, "B", 1)]
    assert all(built == observed for built, observed in kept.items())


def test_lanes_turning_together_into_one_lane_are_spread_onto_free_lanes():
    def mv(n):
        return [Movement(0, 0, n, np.zeros((2, 2)))]

    # dual left turn (A3, A4) seen entering B's leftmost lane first; B has 3 lanes
    pairs = {("A", 3, "B", 2): mv(20), ("A", 4, "B", 2): mv(25), ("A", 0, "C", 0): mv(9),
             ("A", 1, "C", 0): mv(7), ("D", 0, "E", 0): mv(5), ("D", 1, "E", 0): mv(4)}
    kept = lane_pairs(pairs, {"B": 3, "C": 2, "E": 1})
    assert list(kept) == [("A", 0, "C", 0), ("A", 1, "C", 1), ("A", 3, "B", 1),
                          ("A", 4, "B", 2), ("D", 0, "E", 0), ("D", 1, "E", 0)]  # E: one lane
    assert kept[("A", 3, "B", 1)] == ("A", 3, "B", 2) and kept[("A", 1, "C", 1)] == ("A", 1, "C", 0)
    # three lanes into the rightmost of three: 0, 1, 2; lanes already apart stay
    three = lane_pairs({("A", k, "B", 0): mv(5) for k in range(3)}, {"B": 3})
    assert [k[3] for k in three] == [0, 1, 2]
    apart = lane_pairs({("A", 0, "B", 0): mv(5), ("A", 1, "B", 2): mv(5)}, {"B": 3})
    assert list(apart) == [("A", 0, "B", 0), ("A", 1, "B", 2)]


def _band(centre: np.ndarray, width: float = LANE_W) -> np.ndarray:
    """Outline [m] of a lane of ``width`` around a centre-line."""
    t = np.gradient(centre, axis=0)
    n = np.c_[-t[:, 1], t[:, 0]] / np.linalg.norm(t, axis=1)[:, None]
    return np.vstack([centre + n * width / 2, (centre - n * width / 2)[::-1]])


def _stub_case(mirror: float = 1.0, gap: float = 0.5, turn_deg: float = 35.0,
               shift: float = 0.0):
    """A two-lane departure along +x from x = 20 (lanes at y = -1.75 and the outer one at
    -5.25; y mirrored for left-hand traffic), the opposite approach beside it, and a 10 m stub
    that curves into the departure's outer lane ending ``gap`` [m] before it, ``turn_deg`` off
    its axis (a right turn's curved start of the departure, cut off by inference); ``gap`` < 0:
    the stub runs on over the lane, ``shift`` [m] outwards of its centre-line."""
    k = mirror
    lanes = {0: np.c_[np.linspace(20, 80, 31), np.full(31, -1.75 * k)],
             1: np.c_[np.linspace(20, 80, 31), np.full(31, -5.25 * k)],
             2: np.c_[np.linspace(80, 20, 31), np.full(31, 1.75 * k)],
             3: np.c_[np.linspace(80, 20, 31), np.full(31, 5.25 * k)]}
    a = math.radians(turn_deg)
    end = np.array([20.0 - gap, (-5.25 - shift) * k])
    lanes[4] = end - np.outer(np.linspace(10, 0, 6), [math.cos(a), k * math.sin(a)])
    strips = [lane_strip(i, _band(c)) for i, c in lanes.items()]
    directions = {i: (c[-1] - c[0]) / np.linalg.norm(c[-1] - c[0]) for i, c in lanes.items()}
    return carriageway_groups(strips, directions)


@pytest.mark.parametrize("mirror", [1.0, -1.0])
def test_a_curved_departure_stub_is_a_piece_of_the_lane_it_runs_into(mirror):
    """Right- and left-hand traffic alike: the stub joins the lane it runs into."""
    groups = _stub_case(mirror)
    assert len(groups) == 3  # the stub is a carriageway of its own by its axis
    assert junction_stubs(groups) == {4: 1}


def test_a_turning_trace_drawn_over_the_start_of_a_lane_is_a_piece_of_it():
    """The stub runs 5 m on over the departure's outer lane, 1.6 m off its centre-line (a trace
    of turning vehicles drawn as a lane of its own): a piece of that lane."""
    groups = _stub_case(gap=-5.0, shift=1.6, turn_deg=15.0)
    assert len(groups) == 3 and junction_stubs(groups) == {4: 1}
    assert junction_stubs(_stub_case(gap=-5.0, shift=4.5, turn_deg=15.0)) == {}  # beside it


def test_no_stub_across_a_junction_box_or_from_a_crossing_street():
    assert junction_stubs(_stub_case(gap=8.0)) == {}  # beyond the join distance: a box
    assert junction_stubs(_stub_case(turn_deg=80.0)) == {}  # a lane of the cross street
    # two long carriageways end to end are never stubs of each other
    a = lane_strip(0, _band(np.c_[np.linspace(0, 30, 16), np.zeros(16)]))
    b = lane_strip(1, _band(np.c_[np.linspace(33, 60, 16), np.zeros(16)]))
    groups = carriageway_groups([a, b], {0: np.array([1.0, 0.0]), 1: np.array([1.0, 0.0])})
    assert len(groups) == 2 and junction_stubs(groups) == {}


def _split_case(stub_deg: float = -11.0, tilts=(1.5, 0.0, -1.5), length: float = 15.0):
    """SYNTHETIC: a three-lane departure along +x from x = 20 (lanes at y = -1.75, -5.25, -8.75,
    their axes ``tilts`` [°] off as inferred under position noise), the opposite approach beside
    it, and lane 0 (the lowest index: it seeds the grouping), ``length`` [m] from (20, -2)
    ``stub_deg`` off the x axis: the curved trace of turning vehicles drawn over the lanes they
    enter. Returns (strips, directions)."""
    lanes = {}
    for k, (y, tilt) in enumerate(zip((-1.75, -5.25, -8.75), tilts, strict=True), start=1):
        a, x = math.radians(tilt), np.linspace(0, 60, 31)
        lanes[k] = np.c_[20 + x * math.cos(a), y + x * math.sin(a)]
    lanes[4] = np.c_[np.linspace(80, 20, 31), np.full(31, 1.75)]
    lanes[5] = np.c_[np.linspace(80, 20, 31), np.full(31, 5.25)]
    a = math.radians(stub_deg)
    lanes[0] = np.array([20.0, -2.0]) + np.outer(np.linspace(0, length, 8),
                                                 [math.cos(a), math.sin(a)])
    strips = [lane_strip(i, _band(c)) for i, c in lanes.items()]
    directions = {i: (c[-1] - c[0]) / np.linalg.norm(c[-1] - c[0]) for i, c in lanes.items()}
    return strips, directions


def test_a_turning_trace_splitting_a_carriageway_is_a_piece_of_the_lane_it_runs_into():
    """Its axis takes two of the departure's lanes into its carriageway and not the third (a
    leg of one lane that leads nowhere: vehicles into it were not routed); left out, the three
    are one carriageway, and it is a piece of the lane it runs into (lane 2)."""
    strips, directions = _split_case()
    groups = carriageway_groups(strips, directions)
    assert sorted(sorted(s.index for s in ms) for ms, _ in groups) == [[0, 2, 3], [1], [4, 5]]
    assert junction_stubs(groups) == {}  # not a carriageway of short lanes only
    assert splitting_stubs(strips, directions, groups) == {0: 2}
    rest = [s for s in strips if s.index != 0]
    assert sorted(sorted(s.index for s in ms) for ms, _ in carriageway_groups(rest, directions)) \
        == [[1, 2, 3], [4, 5]]


@pytest.mark.parametrize("case", [{"stub_deg": 0.0}, {"stub_deg": -3.0},  # a short lane
                                  {"tilts": (0.0, 0.0, 0.0)},  # one carriageway with it
                                  {"length": 40.0}])  # a lane, not a stub
def test_no_splitting_stub_when_the_carriageway_is_whole_or_the_lane_long(case):
    strips, directions = _split_case(**case)
    assert splitting_stubs(strips, directions, carriageway_groups(strips, directions)) == {}


# ---- made-up weaving section ---------------------------------------------------------------
def _weaving():
    """Two through lanes (+x) over the frame, an on-ramp polygon curving in from below, an
    auxiliary lane beside the through lanes from the ramp's end to the off-ramp, and the
    off-ramp curving out; site metres, y up (the frame is 300 x 100 m)."""
    y0 = -50.0
    main = [_rect(2, y0 + k * LANE_W, 298, y0 + (k + 1) * LANE_W) for k in range(2)]
    aux = _rect(90, y0 - LANE_W, 210, y0)
    def ramp(xs, sign):
        xs = np.asarray(xs, float)
        yc = y0 - LANE_W / 2 - 0.01 * (xs - xs[-1 if sign > 0 else 0]) ** 2
        top = np.c_[xs, yc + LANE_W / 2]
        bottom = np.c_[xs, yc - LANE_W / 2]
        pts = np.vstack([top, bottom[::-1]])
        return np.c_[pts[:, 0] * SCALE, -pts[:, 1] * SCALE], np.c_[xs, yc]
    on_poly, on_c = ramp(np.linspace(90, 40, 26)[::-1], +1)
    off_poly, off_c = ramp(np.linspace(210, 260, 26), -1)
    return main + [aux, on_poly, off_poly], on_c, off_c, y0


def test_weaving_section_lays_ramps_as_branches_and_connects_them(tmp_path):
    polygons, on_c, off_c, y0 = _weaving()
    path = _scenario(tmp_path, "weaving", "freeway", polygons, size=(3000, 1000), bearing=-40.0)
    aux_y = y0 - LANE_W / 2
    through = [np.array([[0.0, y0 + (k + 0.5) * LANE_W], [300.0, y0 + (k + 0.5) * LANE_W]])
               for k in range(2)]
    on = np.vstack([np.c_[np.linspace(20, on_c[0, 0], 5), np.full(5, on_c[0, 1] - 10)], on_c,
                    [[150, aux_y], [180, y0 + 0.5 * LANE_W], [300, y0 + 0.5 * LANE_W]]])
    off = np.vstack([[[0, y0 + 0.5 * LANE_W], [100, y0 + 0.5 * LANE_W], [130, aux_y]], off_c])
    tracks = _tracks(through * 4 + [on] * 4 + [off] * 4, seed=5)
    network = TrackNetwork(tracks, lanes_source="lane file")
    built = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network)
    r = built.report
    branches = {b["polygon"]: b["kind"] for b in r["from_tracks"]["branches"]}
    assert branches == {3: "on", 4: "off"}
    assert r["from_tracks"]["carriageways"] == [r["from_tracks"]["carriageways"][0]]
    moves = r["movement_connections"]
    assert moves["made"] == moves["observed"] >= 2  # ramp -> aux, aux -> off-ramp
    net = read_net(built.net_file)
    counts = sorted(len(net.edge_lanes(e)) for e in net.edge_nodes)
    assert counts == [1, 1, 2, 2, 3]  # two ramps, main before/after, main + auxiliary
    assert r["lanes_matched_fraction"] == 1.0 and r["lane_offset_mean_m"] < 0.1


# ---- the bundled sites' short samples ------------------------------------------------------
def _replay(site, data, network, mode, out):
    job = pipeline.ReplayJob(site=site, data=data, network=network, mode=mode, out=out)
    return pipeline.replay(job).report


@pytest.mark.slow
@pytest.mark.parametrize("site", ["expressway_a", "intersection_a"])
def test_site_from_tracks_replays_exactly_and_models_like_the_osm_network(site, tmp_path):
    data = load_scenario(site).sample_dir  # bundled SYNTHETIC 60-s sample
    built = pipeline.build(pipeline.BuildJob(site=site, out=tmp_path, data=data,
                                             from_tracks=True))
    r = built.report
    assert r["lanes_source"] == "lane file" and "osm" not in json.dumps(r["from_tracks"])
    assert r["movement_connections"]["made"] == r["movement_connections"]["observed"] > 0
    assert r["seconds"] <= 30.0
    exact = _replay(site, data, tmp_path / site, "exact", tmp_path / "exact")
    assert exact["network"].startswith(str(tmp_path / site))
    assert exact["position_error_p99_m"] <= 0.05
    assert exact["lane_agreement"] >= 0.995
    assert exact["vehicles_lost"] == 0 and exact["vehicles_unmatched"] == 0
    model = _replay(site, data, tmp_path / site, "model", tmp_path / "model")
    osm = _replay(site, data, tmp_path / "osm" / site, "model", tmp_path / "model_osm")
    assert model["travel_time_mae_s"] <= 1.2 * osm["travel_time_mae_s"]


@pytest.mark.slow
def test_site_without_lane_file_goes_through_build_replay_conflicts_calibrate(tmp_path):
    """A copy of Expressway A with no lane file (and a recording without laneIds): build
    --from-tracks infers its lanes; replay, conflicts and calibrate run on them."""
    text = (ROOT / "scenarios" / "expressway_a.toml").read_text(encoding="utf-8")
    text = re.sub(r"\n\[lanes\]\n.*?\n(?=\n\[)", "\n", text, flags=re.S)
    text = text.replace('"../networks/', f'"{ROOT}/networks/')
    text = re.sub(r"^refine_lanes = .*\n", "", text, flags=re.M)
    text = text.replace('sample = "samples/', f'sample = "{ROOT}/scenarios/samples/')
    text = text.replace('name = "expressway_a"', 'name = "weave_nolanes"', 1)
    scenario_file = tmp_path / "weave_nolanes.toml"
    scenario_file.write_text(text, encoding="utf-8")
    assert load_scenario(scenario_file).lanes_path is None
    rec = tmp_path / "rec"
    shutil.copytree(ROOT / "scenarios" / "samples" / "expressway_a" / "Trajectories",
                    rec / "Trajectories")
    for f in (rec / "Trajectories").glob("*.csv.gz"):  # a dataset without lane labels
        frame = pd.read_csv(f)
        frame["laneId"] = -1
        frame.to_csv(f, index=False, compression="gzip")
    out = tmp_path / "out"
    site = str(scenario_file)
    built = pipeline.build(pipeline.BuildJob(site=site, out=out, data=rec, from_tracks=True))
    r = built.report
    assert r["lanes_source"] == "inferred from tracks"
    assert (out / "weave_nolanes" / "weave_nolanes.lanes.npy").is_file()
    assert r["from_tracks"]["polygons"] >= 8 and r["edges"] >= 4
    assert r["movement_connections"]["made"] >= 1
    exact = pipeline.replay(pipeline.ReplayJob(site=site, data=rec, out=out, mode="exact")).report
    assert exact["network"].endswith("weave_nolanes.net.xml")
    assert exact["vehicles_lost"] == 0 and exact["position_error_p99_m"] <= 0.05
    assert exact["vehicles_replayed"] >= 0.7 * exact["vehicles_observed"]
    conflicts = pipeline.conflicts(pipeline.ConflictsJob(site=site, data=rec, out=out,
                                                         bootstrap=10)).report
    # lane changes named by the inferred lanes' roles (ramp < auxiliary < mainline): the
    # conflicts job labels the recording's rows with the inferred polygons, as calibrate does
    assert conflicts["lanes_source"] == "inferred from tracks"
    assert conflicts["lanes"]["rows_on_lane"] > 0.8
    for manoeuvre in ("cut_in", "merge", "diverge"):
        assert conflicts["by_type"][manoeuvre]["events"] > 0, manoeuvre
    calibration = pipeline.calibrate(pipeline.CalibrateJob(
        site=site, data=rec, out=out, min_duration=5.0, max_pairs=20, workers=1)).report
    assert calibration["lanes_source"] in ("map-matched on the network", "inferred from tracks")
    assert calibration["lanes"]["rows_on_lane"] > 0.3


def test_carriageway_drawn_in_two_pieces_is_one_road(tmp_path):
    """Two-lane carriageway drawn as two consecutive pieces overlapping 10 m (as inference may
    draw it): one road through the joint, not two roads each run out beyond the frame."""
    y0 = -50.0
    polygons = [_rect(2, y0 + k * LANE_W, 150, y0 + (k + 1) * LANE_W) for k in range(2)]
    polygons += [_rect(140, y0 + k * LANE_W + 0.3, 298, y0 + (k + 1) * LANE_W + 0.3)
                 for k in range(2)]
    path = _scenario(tmp_path, "pieces", "freeway", polygons, size=(3000, 1000), bearing=70.0)
    lanes = [np.array([[0.0, y0 + (k + 0.5) * LANE_W], [145.0, y0 + (k + 0.5) * LANE_W],
                       [300.0, y0 + (k + 0.5) * LANE_W + 0.3]]) for k in range(2)]
    network = TrackNetwork(_tracks(lanes * 3, seed=9), lanes_source="lane file")
    built = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network)
    net = read_net(built.net_file)
    assert net.edges == 1 and net.junctions == 2  # one road, two lanes, end to end
    assert len(net.edge_lanes(next(iter(net.edge_nodes)))) == 2
    assert {int(k): v for k, v in built.report["from_tracks"]["lanes_joined_from_pieces"].items()} == {2: 0, 3: 1}
    assert built.report["movement_connections"]["observed"] == 0  # one lane, no movement


def test_crossroads_build_is_deterministic(crossroads, tmp_path):
    built, _, _ = crossroads
    polygons, lanes = _crossroads()
    path = _scenario(tmp_path, "crossroads", "intersection", polygons)
    network = TrackNetwork(_tracks(_crossroads_paths(lanes)[0]), lanes_source="lane file")
    again = build_site(network.scenario_for(load_scenario(path)), tmp_path / "out",
                       tracks=network)
    assert again.net_file.read_bytes() == built.net_file.read_bytes()
