"""Lane inference against analytic roads of known geometry (not our SUMO samples): straight
multi-lane roads at an odd angle and place, a curved two-lane ramp, with ±0.3 m noise, lane
changes, parked vehicles and vehicles appearing mid-road; movements through a crossroads."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.io.lanes import lane_id_at, load_lane_polygons
from citysim_twin.lane_inference import LaneSettings, assign_roles, infer_lanes, movements
from citysim_twin.lane_inference.evaluate import evaluate
from citysim_twin.lane_inference.geometry import (
    arc_length,
    mean_heading,
    offset_polygon,
    resample,
)
from citysim_twin.lane_inference.infer import InferredLane, _drop_faint
from citysim_twin.lane_inference.outputs import contours_px, lane_rings_m, write_npy
from citysim_twin.tracks import conform

FPS = 10.0


def _vehicle(path: np.ndarray, speed: float, vid: int, rng: np.random.Generator,
             noise: float, t0: float = 0.0) -> pd.DataFrame:
    """Rows of one vehicle driving ``path`` (polyline [m]) at ``speed`` [m/s]."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.r_[0, np.cumsum(seg)]
    n = int(s[-1] / speed * FPS)
    q = np.arange(n) * speed / FPS
    x = np.interp(q, s, path[:, 0]) + rng.normal(0, noise, n)
    y = np.interp(q, s, path[:, 1]) + rng.normal(0, noise, n)
    frame = np.round(t0 * FPS).astype(int) + np.arange(n)
    d = np.gradient(np.column_stack([np.interp(q, s, path[:, 0]), np.interp(q, s, path[:, 1])]),
                    axis=0)
    return pd.DataFrame({"t": frame / FPS, "frame": frame, "car_id": vid, "x": x, "y": y,
                         "heading": np.arctan2(d[:, 1], d[:, 0]), "speed": speed,
                         "length": 4.5, "width": 1.8})


def _table(parts: list[pd.DataFrame]) -> pd.DataFrame:
    df = conform(pd.concat(parts, ignore_index=True))
    df.attrs["fps"] = FPS
    return df


def _straight_road(rng: np.random.Generator, noise: float = 0.3):
    """Three lanes (3.5 m) one way and two lanes (3.2 m) the other, at 30° far from the origin;
    lane changes, parked cars on the shoulder, vehicles entering mid-road."""
    origin = np.array([5400.0, -2300.0])
    u = np.array([np.cos(np.radians(30)), np.sin(np.radians(30))])
    left = np.array([-u[1], u[0]])
    truth = []  # (centre start, centre end, width)
    for k in range(3):  # rightmost lane first, travelling +u
        off = -(k + 0.5) * 3.5
        truth.append((origin + left * off, origin + left * off + u * 300, 3.5))
    for k in range(2):  # travelling -u, on the left side
        off = 1.0 + (k + 0.5) * 3.2
        truth.append((origin + left * off + u * 300, origin + left * off, 3.2))
    parts = []
    vid = 1
    for lane, (a, b, _w) in enumerate(truth):
        for _ in range(12 if lane != 2 else 5):  # lane 2: sparse
            start = rng.uniform(0, 0.3)  # some appear mid-road
            p = np.vstack([a + (b - a) * start, b])
            parts.append(_vehicle(p, rng.uniform(8, 20), vid, rng, noise, rng.uniform(0, 60)))
            vid += 1
    for _ in range(6):  # lane changes lane 0 -> lane 1 over 60 m
        a0, b0, _ = truth[0]
        a1, b1, _ = truth[1]
        p = np.vstack([a0, a0 + (b0 - a0) * 0.4, a1 + (b1 - a1) * 0.6, b1])
        parts.append(_vehicle(p, 15.0, vid, rng, noise, rng.uniform(0, 60)))
        vid += 1
    for _ in range(4):  # parked on the shoulder: never move
        spot = origin + u * rng.uniform(50, 250) - left * 12.0
        df = _vehicle(np.vstack([spot, spot + u * 0.01]), 0.001, vid, rng, noise)
        parts.append(df.iloc[:300] if len(df) > 300 else pd.concat([df] * 50).iloc[:300])
        vid += 1
    return _table(parts), truth


def _offsets(lane_centre: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    u = (b - a) / np.linalg.norm(b - a)
    rel = lane_centre - a
    return np.abs(rel[:, 0] * -u[1] + rel[:, 1] * u[0])


def _match(result, a, b):
    """The inferred lane running along segment a→b (smallest mean offset, same direction)."""
    u = (b - a) / np.linalg.norm(b - a)
    best = None
    for lane in result.lanes:
        if np.cos(lane.heading_rad - np.arctan2(u[1], u[0])) < 0.9:
            continue
        off = _offsets(lane.centreline_m, a, b).mean()
        if best is None or off < best[0]:
            best = (off, lane)
    assert best is not None
    return best


def test_straight_lanes_offsets_widths_and_support():
    rng = np.random.default_rng(7)
    tracks, truth = _straight_road(rng)
    result = infer_lanes(tracks, source="straight fixture")
    assert len(result.lanes) == 5, [lane.describe(i) for i, lane in enumerate(result.lanes)]
    assert result.junctions == []
    for a, b, w in truth:
        off, lane = _match(result, a, b)
        assert off < 0.3
        assert np.percentile(_offsets(lane.centreline_m, a, b), 95) < 0.75
        assert abs(lane.width_m - w) < 0.3
        assert lane.length_m > 200  # vehicles entering mid-road do not shorten the lane
    # parked cars add no lane on the shoulder (12 m right of the road)


def test_curved_ramp():
    rng = np.random.default_rng(3)
    radius = 80.0
    centre = np.array([-300.0, 900.0])
    ang = np.linspace(0, np.radians(100), 200)
    parts = []
    vid = 1
    truths = []
    for k, r in enumerate((radius - 1.8, radius + 1.8)):  # two lanes 3.6 m apart
        path = centre + r * np.column_stack([np.cos(ang), np.sin(ang)])
        truths.append(r)
        for _ in range(15):
            parts.append(_vehicle(path, rng.uniform(8, 14), vid, rng, 0.3, rng.uniform(0, 60)))
            vid += 1
        del k
    result = infer_lanes(_table(parts))
    assert len(result.lanes) == 2
    got = sorted(result.lanes, key=lambda lane: np.hypot(*(lane.centreline_m - centre).T).mean())
    for lane, r in zip(got, truths, strict=True):
        dist = np.abs(np.hypot(*(lane.centreline_m - centre).T) - r)
        assert dist.mean() < 0.3
        assert np.percentile(dist, 95) < 0.75
        assert abs(lane.width_m - 3.6) < 0.3
        assert lane.length_m > 0.8 * r * np.radians(100)
    assign_roles(result.lanes, "intersection")
    assert {lane.role for lane in result.lanes} == {"approach"}  # a left-hand curve


def _crossroads(rng: np.random.Generator):
    """One lane each way on an east-west and a north-south road; vehicles go through or turn
    right. Returns the tracks and the true (entry heading, turn) counts."""
    parts = []
    vid = 1
    counts: dict[tuple[str, str], int] = {}
    half = 1.75
    for _ in range(30):
        # eastbound (y = -half) through
        p = np.array([[-120.0, -half], [120.0, -half]])
        parts.append(_vehicle(p, 10.0, vid, rng, 0.2, rng.uniform(0, 100)))
        counts[("EB", "through")] = counts.get(("EB", "through"), 0) + 1
        vid += 1
    for _ in range(20):
        # northbound (x = +half) through
        p = np.array([[half, -120.0], [half, 120.0]])
        parts.append(_vehicle(p, 10.0, vid, rng, 0.2, rng.uniform(0, 100)))
        vid += 1
    for _ in range(15):
        # eastbound turning right to southbound (x = -half) with a quarter circle of radius 6
        a = np.linspace(np.pi / 2, 0, 20)
        arc = np.column_stack([-7.75 + 6 * np.cos(a), -half - 6 + 6 * np.sin(a)])
        p = np.vstack([[-120.0, -half], arc, [-half, -120.0]])
        parts.append(_vehicle(p, 8.0, vid, rng, 0.2, rng.uniform(0, 100)))
        vid += 1
    return _table(parts)


def test_movements_through_a_crossroads():
    rng = np.random.default_rng(11)
    tracks = _crossroads(rng)
    result = infer_lanes(tracks)
    assert len(result.junctions) >= 1
    # each leg's lane, outside the junction
    georef = Georeference.from_anchor(origin_lat=28.0, origin_lon=-81.0, px_per_m=20.0,
                                     image_x_bearing_deg=0.0, anchor_px=(1000.0, 1000.0))
    assign_roles(result.lanes, "intersection")
    result.polygons_px = contours_px(lane_rings_m(result, False), georef)
    polys = [p.reshape(-1, 2).astype(float) for p in result.polygons_px]
    X, Y = georef.site_to_px(result.samples.x, result.samples.y)
    labels = lane_id_at(polys, X, Y)
    moves = movements(result.samples, labels, result.lanes)
    turns: dict[str, int] = {}
    for m in moves:
        turns[m.turn] = turns.get(m.turn, 0) + m.vehicles
    assert turns.get("right", 0) == 15
    assert turns.get("through", 0) == 50
    assert sum(sum(m.counts.values()) for m in moves) == 65


def test_lane_file_round_trip(tmp_path):
    rng = np.random.default_rng(5)
    tracks, _ = _straight_road(rng, noise=0.1)
    georef = Georeference.from_anchor(origin_lat=30.6, origin_lon=104.06, px_per_m=8.0,
                                     image_x_bearing_deg=0.0, anchor_px=(2560.0, 1440.0))
    # the straight fixture sits at (5400, -2300) m: shift it into a 5120 x 2880 px frame
    shifted = tracks.copy()
    shifted["x"] -= 5400.0 - 120.0
    shifted["y"] -= -2300.0 - (-250.0)
    shifted.attrs["fps"] = FPS
    result = infer_lanes(shifted)
    contours = contours_px(lane_rings_m(result, False), georef, (5120, 2880))
    path = write_npy(tmp_path / "x.lanes.npy", contours)
    loaded = load_lane_polygons(path, frame_size_px=(5120, 2880), expected_count=len(contours))
    assert len(loaded) == len(result.lanes) == 5
    assert all(c.dtype == np.int32 and c.shape[1:] == (1, 2) for c in contours)
    # the reference comparison on the fixture's own truth polygons: all matched, small offsets
    rings = [np.column_stack(georef.px_to_site(p[:, 0], p[:, 1])) for p in loaded]
    ev = evaluate(result.lanes, rings, list(range(len(rings))))
    fig = ev.figures()
    assert fig["lanes_matched_fraction"] == 1.0
    assert fig["offset_mean_m"] < 0.1  # 1 px = 0.125 m of rounding
    assert fig["lanes_without_polygon"] == 0


def test_no_vehicles_and_no_moving_vehicles():
    empty = _table([_vehicle(np.array([[0.0, 0.0], [10.0, 0.0]]), 5.0, 1,
                             np.random.default_rng(0), 0.0)]).iloc[:0]
    with pytest.raises(UserInputError, match="fixture.csv: no vehicles"):
        infer_lanes(empty, source="fixture.csv")
    rng = np.random.default_rng(1)
    parked = _table([_vehicle(np.array([[0.0, 0.0], [0.2, 0.0]]), 0.05, k, rng, 0.05)
                     for k in range(1, 4)])
    with pytest.raises(UserInputError, match="parked.csv: no moving vehicles"):
        infer_lanes(parked, source="parked.csv", settings=LaneSettings())


def test_freeway_roles_mainline_and_ramp():
    """Two 3.6 m mainline lanes (300 m, travelling -x at an odd place) and an off-ramp leaving
    the right lane at 9°: two mainline lanes and a ramp."""
    rng = np.random.default_rng(21)
    parts = []
    vid = 1
    y0 = 800.0
    for k in range(2):
        y = y0 + 1.8 + k * 3.6  # travelling -x: the right-hand lane is the upper one (y larger)
        for _ in range(15):
            p = np.array([[2000.0, y], [1700.0, y]])
            parts.append(_vehicle(p, rng.uniform(20, 30), vid, rng, 0.3, rng.uniform(0, 60)))
            vid += 1
    right = y0 + 1.8 + 3.6
    for _ in range(12):  # off-ramp from the right lane at x = 1900, 9° to the right (+y)
        a = np.radians(9.0)
        p = np.array([[2000.0, right], [1900.0, right],
                      [1900.0 - 120 * np.cos(a), right + 120 * np.sin(a)]])
        parts.append(_vehicle(p, rng.uniform(15, 22), vid, rng, 0.3, rng.uniform(0, 60)))
        vid += 1
    result = infer_lanes(_table(parts))
    assign_roles(result.lanes, "freeway")
    roles = sorted(lane.role for lane in result.lanes)
    assert roles.count("mainline") == 2, [lane.describe(i) for i, lane in enumerate(result.lanes)]
    assert "ramp" in roles
    for lane in result.lanes:
        if lane.role == "mainline":
            assert lane.length_m > 250
            assert abs(lane.width_m - 3.6) < 0.3


def _lane(xy: np.ndarray, width: float = 3.5) -> InferredLane:
    xy = resample(np.asarray(xy, float), 1.0)
    return InferredLane(xy, width, mean_heading(xy), float(arc_length(xy)[-1]))


def test_evaluation_extent_and_junction_pieces():
    """Hand-made reference: two 3.5 m lanes 100 m long, 20 m apart (a wide median), and a
    junction square across both in the middle. A lane running on 60 m past the drawn end is
    judged on its drawn part; a lane far outside every polygon is beyond the extent; a lane in
    the median (inside the drawn extent, in no polygon) is a lane without polygon; a polygon
    crossing the junction needs a lane on each side of it."""
    a = np.array([[0.0, -1.75], [100.0, -1.75], [100.0, 1.75], [0.0, 1.75]])
    b = a + [0.0, 20.0]
    junction = np.array([[45.0, -5.0], [55.0, -5.0], [55.0, 25.0], [45.0, 25.0]])
    rings = [a, b, junction]
    on_a = _lane([[1.0, 0.1], [160.0, 0.1]])  # on past a's end (traffic the file does not draw)
    far = _lane([[300.0, 200.0], [400.0, 200.0]])
    median = _lane([[5.0, 10.0], [95.0, 10.0]])
    b_west = _lane([[1.0, 20.0], [44.0, 20.0]])
    b_east = _lane([[56.0, 20.0], [99.0, 20.0]])
    ev = evaluate([on_a, far, median, b_west, b_east], rings, [0, 1], junctions_m=[junction])
    fig = ev.figures()
    assert fig["inferred_beyond_extent"] == [1]
    assert fig["inferred_without_polygon"] == [2]
    assert fig["lanes_matched_fraction"] == 1.0 and fig["junction_clipped_polygons"] == [0, 1]
    assert [p["lane"] for p in ev.per_polygon[1]["pieces"]] == [3, 4]
    # without its east piece, b is not matched (the west piece alone is not the polygon)
    ev = evaluate([on_a, far, median, b_west], rings, [0, 1], junctions_m=[junction])
    assert ev.figures()["unmatched_polygons"] == [1]
    # and without junction areas neither piece covers half of b
    assert 1 not in evaluate([on_a, b_west, b_east], rings, [0, 1]).matched


def _drive(path: np.ndarray, rng: np.random.Generator, vid: int, noise: float,
           start: float = 0.0) -> pd.DataFrame:
    """One vehicle along ``path`` from ``start`` (share of its length: appears mid-frame)."""
    path = resample(path, 1.0)
    path = path[int(start * (len(path) - 1)):]
    return _vehicle(path, rng.uniform(18, 26), vid, rng, noise, rng.uniform(0, 240))


def _road_frame(origin: tuple[float, float], heading_deg: float):
    """(unit axis, ``pt(s, d)``: points [m] at ``s`` along the axis and ``d`` to its left)."""
    h = np.radians(heading_deg)
    u = np.array([np.cos(h), np.sin(h)])
    left = np.array([-u[1], u[0]])

    def pt(s, d):
        return (np.asarray(origin) + np.outer(np.atleast_1d(s), u)
                + np.outer(np.atleast_1d(d), left))
    return u, pt


def test_left_hand_expressway_merging_ramp_noise_and_dropped_rows():
    """Left-hand traffic (a place not ours: 4 km from the origin, heading 205°): three 3.6 m
    lanes travel along +u on the LEFT of the median, two 3.4 m lanes back on the right; a
    curved on-ramp (R = 300 m, so long that its vehicles make the first strip, whose reference
    bends through the carriageway) joins from the outside (left) into an auxiliary lane whose
    vehicles change into the outer lane over 40 m; parked cars, vehicles appearing mid-frame,
    σ 0.3 m noise and 1 % of rows dropped. Every drawn lane is matched by one inferred lane
    (no pieces), no lane without a polygon, offsets and widths on target."""
    rng = np.random.default_rng(11)
    u, pt = _road_frame((-3650.0, 1720.0), 205.0)
    s = np.linspace(0.0, 320.0, 321)
    lanes, widths = [], []
    for k in range(3):  # +u on the left of the median (left-hand traffic)
        lanes.append(pt(s, 1.5 + (k + 0.5) * 3.6))
        widths.append(3.6)
    for k in range(2):  # -u on the right
        lanes.append(pt(s[::-1], -(1.5 + (k + 0.5) * 3.4)))
        widths.append(3.4)
    d_aux = 1.5 + 3.5 * 3.6
    aux_s = np.linspace(120.0, 230.0, 111)
    aux = pt(aux_s, d_aux)
    # ramp: an arc of R = 300 m ending tangent to the auxiliary lane at s = 120 (from the left)
    ang = np.linspace(np.radians(35.0), 0.0, 90)
    ramp = pt(120.0 - 300.0 * np.sin(ang), d_aux + 300.0 * (1.0 - np.cos(ang)))
    parts, vid = [], 1
    for k, path in enumerate(lanes):
        for _ in range(40 if k != 2 else 12):  # lane 2 (the inner +u lane): sparse
            start = rng.uniform(0.0, 0.5) if rng.random() < 0.1 else 0.0
            parts.append(_drive(path, rng, vid, 0.3, start))
            vid += 1
    outer = lanes[2]
    for _ in range(30):  # ramp -> auxiliary lane -> outer lane (a lane change over 40 m)
        at = rng.uniform(150.0, 185.0)
        on_aux = aux[aux_s <= at]
        rest = outer[s >= at + 40.0]
        parts.append(_drive(np.vstack([ramp, on_aux, rest]), rng, vid, 0.3))
        vid += 1
    for _ in range(3):  # parked on the right shoulder
        spot = pt(rng.uniform(40, 280), -9.5)[0]
        df = _vehicle(np.vstack([spot, spot + u * 0.01]), 0.001, vid, rng, 0.3)
        parts.append(pd.concat([df] * 60).iloc[:600])
        vid += 1
    tracks = _table(parts)
    tracks = tracks[rng.random(len(tracks)) >= 0.01].reset_index(drop=True)
    tracks.attrs["fps"] = FPS
    result = infer_lanes(tracks, source="left-hand fixture")
    rings = [offset_polygon(c, w) for c, w in zip(lanes, widths, strict=True)]
    rings += [offset_polygon(aux, 3.6), offset_polygon(resample(ramp, 1.0), 3.6)]
    ev = evaluate(result.lanes, rings, list(range(len(rings))))
    fig = ev.figures()
    described = [lane.describe(i) for i, lane in enumerate(result.lanes)]
    assert fig["lanes_matched_fraction"] == 1.0, (fig, described)
    assert fig["lanes_without_polygon"] == 0, (fig, described)
    assert fig["offset_mean_m"] <= 0.3 and fig["offset_p95_m"] <= 0.75
    assert fig["width_error_mean_m"] <= 0.3
    for k in range(5):  # the through lanes in one piece each
        assert ev.per_polygon[k]["coverage"] >= 0.9, (k, ev.per_polygon[k], described)
    assert len(result.lanes) <= len(rings) + 1, described


def test_lane_changes_make_no_lane_a_faint_slip_road_stays():
    """Two busy 3.6 m lanes (100 vehicles each, travelling 160° at an odd place): 8 vehicles
    change from one to the other over 16 m at about the same place (a faint diagonal trace
    between them, no lane); 6 vehicles leave the outer lane at 20° onto a slip road of their
    own (faint, but a lane: it does not end on another lane)."""
    rng = np.random.default_rng(4)
    h = np.radians(160.0)
    _, pt = _road_frame((920.0, -4410.0), 160.0)
    s = np.linspace(0.0, 260.0, 261)
    inner, outer = pt(s, 1.8), pt(s, -1.8)
    parts, vid = [], 1
    for path in (inner, outer):
        for _ in range(100):
            parts.append(_drive(path, rng, vid, 0.3))
            vid += 1
    for _ in range(8):
        at = rng.uniform(98.0, 102.0)
        parts.append(_drive(np.vstack([outer[s <= at], inner[s >= at + 16.0]]), rng, vid, 0.3))
        vid += 1
    a = np.radians(20.0)
    slip = pt(150.0 + np.arange(0.0, 90.0) * np.cos(a), -1.8 - np.arange(0.0, 90.0) * np.sin(a))
    for _ in range(6):
        parts.append(_drive(np.vstack([outer[s < 150.0], slip]), rng, vid, 0.3))
        vid += 1
    result = infer_lanes(_table(parts), source="lane-change fixture")
    described = [lane.describe(i) for i, lane in enumerate(result.lanes)]
    off_axis = [lane for lane in result.lanes if np.cos(lane.heading_rad - h) < np.cos(np.radians(5))]
    assert len(off_axis) == 1, described  # the slip road only, no trace between the two lanes
    assert np.cos(off_axis[0].heading_rad - (h - a)) > np.cos(np.radians(5)), described
    assert off_axis[0].length_m > 60.0, described


def test_drop_faint_lane_change_trace_rule():
    """``_drop_faint`` on hand-made lanes: a faint diagonal from one busy lane onto the other
    (a lane-change trace, as a ramp's merging vehicles leave beside an auxiliary lane) goes; a
    faint lane leaving a busy one and ending away from every lane, and a busy diagonal, stay."""
    x = np.arange(0.0, 200.0, 1.0)
    a = _lane(np.column_stack([x, np.zeros_like(x)]))
    b = _lane(np.column_stack([x, np.full_like(x, 3.7)]))
    trace = _lane([[80.0, 0.1], [95.0, 3.6]])
    slip = _lane([[120.0, -0.1], [160.0, -14.0]])
    busy = _lane([[30.0, 0.2], [45.0, 3.5]])
    for lane, peak in ((a, 50.0), (b, 45.0), (trace, 1.3), (slip, 1.3), (busy, 30.0)):
        lane.peak = peak
    kept = _drop_faint([a, b, trace, slip, busy], LaneSettings())
    assert [lane.peak for lane in kept] == [50.0, 45.0, 1.3, 30.0]
    assert any(lane is slip for lane in kept) and not any(lane is trace for lane in kept)
