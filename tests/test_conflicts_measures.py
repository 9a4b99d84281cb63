"""Closed-form and shapely-referenced checks of the box TTC / centre TTC / DRAC kernels."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from citysim_twin.safety.measures import (
    Boxes,
    box_ttc,
    boxes_overlap,
    centre_ttc,
    drac,
    heading_difference_deg,
)
from citysim_twin.safety.pruning import overlapping_pairs
from citysim_twin.tracks import corners_from_pose


def one(x, y, h, v, length=4.5, width=1.8):
    return Boxes.from_pose([x], [y], [h], [v], [length], [width])


def test_head_on_ttc_is_gap_over_closing_speed():
    a = one(0.0, 0.0, 0.0, 10.0)
    b = one(50.0, 0.0, np.pi, 15.0)
    ttc, overlap = box_ttc(a, b)
    assert not overlap[0]
    assert ttc[0] == pytest.approx((50.0 - 4.5) / 25.0, abs=1e-12)
    # centre-point TTC: centre distance / closing speed
    assert centre_ttc(a, b)[0] == pytest.approx(50.0 / 25.0, abs=1e-12)


def test_following_at_constant_speeds_ttc_and_drac():
    gap = 20.0
    follower = one(0.0, 0.0, 0.3, 14.0)
    leader = one((gap + 4.5) * np.cos(0.3), (gap + 4.5) * np.sin(0.3), 0.3, 9.0)
    ttc, overlap = box_ttc(follower, leader)
    assert ttc[0] == pytest.approx(gap / 5.0, abs=1e-9)
    assert drac(follower, leader, ttc)[0] == pytest.approx(5.0**2 / (2 * gap), rel=1e-9)
    # the leader driving away: no collision, and no DRAC
    ttc2, _ = box_ttc(one(0, 0, 0, 9.0), one(30, 0, 0, 14.0))
    assert np.isinf(ttc2[0])
    assert drac(one(0, 0, 0, 9.0), one(30, 0, 0, 14.0), ttc2)[0] == 0.0


def test_perpendicular_crossing_box_ttc():
    # A eastbound at 10 m/s reaches x = 0 at t = 5; B northbound at 8 m/s reaches y = 0 at t = 5
    a = one(-50.0, 0.0, 0.0, 10.0)
    b = one(0.0, -40.0, np.pi / 2, 8.0)
    ttc, _ = box_ttc(a, b)
    # contact when both |x_A| ≤ L/2 + W/2 and |y_B| ≤ L/2 + W/2: the later of the two entries
    reach = 4.5 / 2 + 1.8 / 2
    assert ttc[0] == pytest.approx(max((50 - reach) / 10.0, (40 - reach) / 8.0), abs=1e-12)


def test_parallel_lanes_never_conflict():
    a = Boxes.from_pose([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [10.0, 10.0], [4.5, 4.5], [1.8, 1.8])
    b = Boxes.from_pose([-30.0, 5.0], [3.5, 3.5], [0.0, 0.0], [20.0, 10.0], [4.5, 4.5], [1.8, 1.8])
    ttc, overlap = box_ttc(a, b)
    assert np.isinf(ttc).all() and not overlap.any()


def test_overlap_is_flagged_not_a_tiny_ttc():
    a = one(0.0, 0.0, 0.0, 10.0)
    b = one(3.0, 0.5, 0.2, 5.0)
    ttc, overlap = box_ttc(a, b)
    assert overlap[0] and np.isnan(ttc[0])
    assert boxes_overlap(a, b)[0]


def test_horizon_cuts_late_contacts():
    a, b = one(0, 0, 0, 10.0), one(100, 0, np.pi, 10.0)
    assert np.isinf(box_ttc(a, b, horizon=3.0)[0][0])
    assert box_ttc(a, b, horizon=6.0)[0][0] == pytest.approx((100 - 4.5) / 20.0)


def test_heading_difference_wraps():
    assert heading_difference_deg(np.array([3.1]), np.array([-3.1]))[0] == pytest.approx(
        np.degrees(2 * np.pi - 6.2))


def _random_boxes(rng, n):
    return Boxes.from_pose(rng.uniform(-12, 12, n), rng.uniform(-12, 12, n),
                           rng.uniform(-np.pi, np.pi, n), rng.uniform(0, 15, n),
                           rng.uniform(2.0, 12.0, n), rng.uniform(1.0, 2.6, n))


def _polygons(b: Boxes) -> np.ndarray:
    c = corners_from_pose(b.x, b.y, b.heading, 2 * b.half_length, 2 * b.half_width)
    return shapely.polygons(np.concatenate([c, c[:, :1]], axis=1))


def test_static_overlap_agrees_with_shapely_on_random_pairs():
    rng = np.random.default_rng(7)
    n = 20_000
    a, b = _random_boxes(rng, n), _random_boxes(rng, n)
    ours = boxes_overlap(a, b)
    pa, pb = _polygons(a), _polygons(b)
    theirs = shapely.intersects(pa, pb)
    # a disagreement is only tolerated within 1e-6 m of touching
    false_pos = ours & ~theirs
    false_neg = ~ours & theirs
    assert np.all(shapely.distance(pa[false_pos], pb[false_pos]) <= 1e-6)
    shrunk = shapely.intersects(shapely.buffer(pa[false_neg], -1e-6),
                                shapely.buffer(pb[false_neg], -1e-6))
    assert not shrunk.any()
    assert 0.1 < ours.mean() < 0.9  # the sample exercises both outcomes


def test_box_ttc_agrees_with_shapely_minkowski_reference():
    """TTC against an independent construction: the boxes touch when −w·t enters the
    Minkowski difference B ⊖ A (shapely convex hull), intersected with the ray (shapely)."""
    rng = np.random.default_rng(11)
    n = 12_000
    a, b = _random_boxes(rng, n), _random_boxes(rng, n)
    horizon = 5.0
    ttc, overlap = box_ttc(a, b, horizon)
    ca = corners_from_pose(a.x, a.y, a.heading, 2 * a.half_length, 2 * a.half_width)
    cb = corners_from_pose(b.x, b.y, b.heading, 2 * b.half_length, 2 * b.half_width)
    diff = (cb[:, :, None, :] - ca[:, None, :, :]).reshape(n, 16, 2)
    hull = shapely.convex_hull(shapely.multipoints(diff))
    wx, wy = b.vx - a.vx, b.vy - a.vy
    ray = shapely.linestrings(np.stack([np.zeros((n, 2)), np.c_[-wx, -wy] * horizon], axis=1))
    origin_in = shapely.intersects(hull, shapely.points(np.zeros((n, 2))))
    inside = shapely.intersection(ray, hull)
    # first point of the ray inside the hull: distance from the origin along the ray
    ref = np.full(n, np.inf)
    hit = ~shapely.is_empty(inside) & ~origin_in
    speed = np.hypot(wx, wy)
    ref[hit] = shapely.distance(shapely.points(np.zeros((hit.sum(), 2))), inside[hit]) / speed[hit]
    ref[origin_in] = np.nan
    assert (overlap == origin_in).mean() > 0.999
    both = np.isfinite(ttc) & np.isfinite(ref)
    # agreement in position along the relative path: |Δt| · |w| ≤ 1e-6 m
    assert np.max(np.abs(ttc[both] - ref[both]) * speed[both]) <= 1e-6
    agree = (np.isfinite(ttc) == np.isfinite(ref)) | (np.isnan(ttc) == np.isnan(ref))
    mismatch = ~agree
    # a mismatch is only allowed for grazing contacts (distance from the ray to the hull ≈ 0)
    if mismatch.any():
        gap = shapely.distance(ray[mismatch], hull[mismatch])
        assert np.all(gap <= 1e-6)
    assert both.sum() > 1000 and (~np.isfinite(ref) & ~np.isnan(ref)).sum() > 1000


def test_sweep_and_prune_finds_every_overlapping_pair():
    rng = np.random.default_rng(3)
    n = 600
    group = rng.integers(0, 5, n)
    x0 = rng.uniform(0, 100, n)
    y0 = rng.uniform(0, 100, n)
    x1, y1 = x0 + rng.uniform(0, 15, n), y0 + rng.uniform(0, 15, n)
    i, j = overlapping_pairs(group, x0, x1, y0, y1)
    got = {(min(p, q), max(p, q)) for p, q in zip(i.tolist(), j.tolist())}
    brute = {(p, q) for p in range(n) for q in range(p + 1, n)
             if group[p] == group[q] and x0[q] <= x1[p] and x0[p] <= x1[q]
             and y0[q] <= y1[p] and y0[p] <= y1[q]}
    assert got == brute and len(i) == len(got)
