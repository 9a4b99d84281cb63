"""Property-based round trips pixel ↔ feet ↔ site ↔ local tmerc ↔ WGS84 ↔ SUMO (millimetres)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from citysim_twin.geo import (
    Georeference,
    course_to_heading,
    heading_to_course,
    wrap_angle,
)
from citysim_twin.scenario import list_sites, load_scenario

MM = 1e-3
SCENARIOS = {name: load_scenario(name) for name in list_sites()}

site_names = st.sampled_from(sorted(SCENARIOS))
pixels = st.tuples(st.floats(-500, 6000), st.floats(-500, 3500))
offsets = st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6))


def _georef(name, net_offset=(0.0, 0.0)):
    return SCENARIOS[name].georef.with_net_offset(net_offset)


@settings(max_examples=200, deadline=None)
@given(site_names, pixels, offsets)
def test_pixel_feet_site_local_wgs84_sumo_round_trip(name, px, net_offset):
    g = _georef(name, net_offset)
    X, Y = px
    Xft, Yft = g.px_to_ft(X, Y)
    x, y = g.ft_to_site(Xft, Yft)
    e, n = g.site_to_local(x, y)
    lon, lat = g.local_to_wgs84(e, n)
    sx, sy = g.local_to_sumo(e, n)
    # and all the way back
    e2, n2 = g.wgs84_to_local(lon, lat)
    assert math.hypot(e2 - e, n2 - n) < MM
    x2, y2 = g.sumo_to_site(sx, sy)
    assert math.hypot(x2 - x, y2 - y) < MM
    x3, y3 = g.wgs84_to_site(lon, lat)
    assert math.hypot(x3 - x, y3 - y) < MM
    X4, Y4 = g.site_to_px(x3, y3)
    # a millimetre in metres is this many pixels
    assert math.hypot(X4 - X, Y4 - Y) < MM * g.px_per_m
    assert Xft == pytest.approx(X * g.ft_per_px) and Yft == pytest.approx(Y * g.ft_per_px)
    assert y == pytest.approx(-Yft * 0.3048)  # y flipped


@settings(max_examples=100, deadline=None)
@given(site_names, pixels, pixels)
def test_distances_are_preserved_to_the_millimetre(name, a, b):
    """The chain is a similarity at scale 1: ground distances survive pixel → SUMO."""
    g = _georef(name, (123.0, -456.0))
    xa, ya = g.px_to_site(*a)
    xb, yb = g.px_to_site(*b)
    sa, sb = g.site_to_sumo(xa, ya), g.site_to_sumo(xb, yb)
    d_site = math.hypot(xb - xa, yb - ya)
    d_sumo = math.hypot(sb[0] - sa[0], sb[1] - sa[1])
    # tmerc scale error within a few hundred metres of the centre is < 1e-5
    assert abs(d_sumo - d_site) < MM + 1e-5 * d_site


@settings(max_examples=200, deadline=None)
@given(st.floats(0, 360, exclude_max=True))
def test_course_heading_round_trip(course):
    h = course_to_heading(course)
    assert -math.pi < h <= math.pi
    back = float(heading_to_course(h))
    assert 0 <= back < 360
    assert abs((back - course + 180) % 360 - 180) < 1e-9


@settings(max_examples=100, deadline=None)
@given(site_names, st.floats(-math.pi, math.pi))
def test_heading_bearing_round_trip(name, heading):
    g = _georef(name)
    bearing = g.site_heading_to_bearing(heading)
    assert abs(float(wrap_angle(g.bearing_to_site_heading(bearing) - heading))) < 1e-9


def test_course_conventions():
    # course 0 = image +X = site +x; course 90 = image +Y (down) = site −y
    assert float(course_to_heading(0.0)) == 0.0
    assert float(course_to_heading(90.0)) == pytest.approx(-math.pi / 2)
    assert float(course_to_heading(270.0)) == pytest.approx(math.pi / 2)
    assert 0.0 <= float(heading_to_course(1e-300)) < 360.0  # mod of a tiny negative


@settings(max_examples=30, deadline=None)
@given(site_names, st.floats(-math.pi, math.pi), st.floats(0.98, 1.02),
       st.tuples(st.floats(-200, 200), st.floats(-200, 200)))
def test_fitted_georeference_recovers_a_known_transform(name, rotation, scale, shift):
    """Points whose WGS84 position comes from a known similarity: the fit finds it (≤ 1 mm)."""
    base = _georef(name)
    truth = Georeference(
        origin_lat=base.origin_lat, origin_lon=base.origin_lon, ft_per_px=base.ft_per_px,
        rotation_rad=rotation, translation_m=shift, scale=scale, approximate=False,
    )
    rng = np.random.default_rng(0)
    x, y = rng.uniform(0, 200, 50), rng.uniform(-150, 0, 50)
    lon, lat = truth.site_to_wgs84(x, y)
    fitted = base.fitted_to_wgs84(x, y, lon, lat)
    assert fitted.fit.max_m < MM
    assert fitted.scale == pytest.approx(scale, abs=1e-7)
    assert abs(float(wrap_angle(fitted.rotation_rad - rotation))) < 1e-7
    px, py = rng.uniform(0, 3000, 20), rng.uniform(-2000, 0, 20)
    e1, n1 = fitted.site_to_local(px, py)
    e2, n2 = truth.site_to_local(px, py)
    assert np.hypot(e1 - e2, n1 - n2).max() < MM


def test_inplace_conversions_match_the_default():
    rng = np.random.default_rng(5)
    X, Y, course = rng.uniform(-1e4, 1e4, 1000), rng.uniform(-1e4, 1e4, 1000), rng.uniform(0, 360, 1000)
    x, y = Georeference.ft_to_site(X, Y)
    h = course_to_heading(course)
    X2, Y2, c2 = X.copy(), Y.copy(), course.copy()
    xi, yi = Georeference.ft_to_site(X2, Y2, inplace=True)
    hi = course_to_heading(c2, inplace=True)
    assert xi is X2 and hi is c2
    np.testing.assert_array_equal(xi, x)
    np.testing.assert_array_equal(yi, y)
    np.testing.assert_array_equal(hi, h)
