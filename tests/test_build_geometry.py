"""Unit tests of the build's geometry: lane strips, carriageways, right-hand directions."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.network.geometry import nearest_on_polyline
from citysim_twin.network.refine import strip_directions
from citysim_twin.network.strips import (
    check_inside_frame,
    group_carriageways,
    lane_strip,
)


def rect(x0, x1, y0, y1):
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], float)


def test_strip_of_a_rectangle_has_its_width_and_centre_line():
    s = lane_strip(0, rect(0, 100, 2, 5.5))
    assert s.width == pytest.approx(3.5, abs=1e-9)
    assert np.allclose(s.centre[:, 1], 3.75)
    assert s.length == pytest.approx(100.0)


def test_curved_band_width_is_measured_across_the_curve():
    # a quarter ring of radius 50 m, 4 m wide: cuts across a straight axis would look wider
    a = np.linspace(0, np.pi / 2, 60)
    outer = np.c_[54 * np.cos(a), 54 * np.sin(a)]
    inner = np.c_[50 * np.cos(a), 50 * np.sin(a)][::-1]
    s = lane_strip(0, np.vstack([outer, inner]))
    mid = s.widths[len(s.widths) // 4: 3 * len(s.widths) // 4]
    assert np.median(mid) == pytest.approx(4.0, abs=0.25)


def test_two_carriageways_get_right_hand_directions():
    # road along x with a 3 m median: lanes at y = 1.75, 5.25 (north) and -4.75, -8.25 (south)
    strips = [lane_strip(i, rect(0, 200, y - 1.75, y + 1.75))
              for i, y in enumerate([1.75, 5.25, -4.75, -8.25])]
    groups = group_carriageways(strips)
    assert sorted(sorted(s.index for s in g) for g in groups) == [[0, 1], [2, 3]]
    d = strip_directions(strips)
    # right-hand traffic: the north carriageway runs west (-x), the south one east (+x)
    assert d[0][0] < -0.99 and d[1][0] < -0.99
    assert d[2][0] > 0.99 and d[3][0] > 0.99


def test_polygons_outside_the_frame_are_named():
    polys = [rect(10, 100, 10, 50), rect(3800, 3900, 10, 50)]
    with pytest.raises(UserInputError, match="lane 1"):
        check_inside_frame(polys, (3840, 2160), "lanes.npy")


def test_nearest_on_polyline_distance_and_interior():
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    hit = nearest_on_polyline(np.array([[5.0, 1.0], [12.0, 5.0], [-3.0, 0.0]]), line)
    assert np.allclose(hit.distance, [1.0, 2.0, 3.0])
    assert hit.interior.tolist() == [True, True, False]
    assert hit.station[1] == pytest.approx(15.0)
