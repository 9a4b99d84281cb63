"""Lane polygons: the real CitySim files, the official last-match rule, safe unpickling."""

from __future__ import annotations

import os
import pickle

import numpy as np
import pytest

from citysim_twin.errors import UserInputError
from citysim_twin.io.lanes import (
    MAX_RASTER_PIXELS,
    lane_id_at,
    lane_raster,
    load_lane_polygons,
    points_strictly_inside,
)
from citysim_twin.paths import networks_dir

LANE_FILES = {
    "University@AlafayaLanes.npy": 47,
    "ExpresswayALanes.npy": 12,
    "FreewayBLanes.npy": 6,
    "FreewayCLanes.npy": 8,
    "McCulloch@SeminoleLanes.npy": 10,
}


@pytest.mark.parametrize(("name", "count"), sorted(LANE_FILES.items()))
def test_real_lane_files_load_with_official_counts(name, count):
    polygons = load_lane_polygons(networks_dir() / "citysim_lanes" / name)
    assert len(polygons) == count
    for poly in polygons:
        assert poly.dtype == np.float64 and poly.ndim == 2 and poly.shape[1] == 2
        assert len(poly) >= 3
        assert np.all(poly == np.round(poly))  # OpenCV contours are integer pixels


def test_real_file_matches_trusted_numpy_load():
    path = networks_dir() / "citysim_lanes" / "ExpresswayALanes.npy"
    trusted = np.load(path, allow_pickle=True)  # our own bundled file: trusted
    ours = load_lane_polygons(path)
    for a, b in zip(trusted, ours, strict=True):
        np.testing.assert_array_equal(a.reshape(-1, 2), b)


def test_last_match_wins_on_real_junction_regions():
    """Intersection A's junction regions 39-46 overlap: the highest index must win."""
    polygons = load_lane_polygons(networks_dir() / "citysim_lanes" / "University@AlafayaLanes.npy")
    rng = np.random.default_rng(1)
    X = rng.uniform(0, 3840, 200_000)
    Y = rng.uniform(0, 2160, 200_000)
    ids = lane_id_at(polygons, X, Y)
    Xi, Yi = np.trunc(X), np.trunc(Y)
    masks = np.array([points_strictly_inside(p, Xi, Yi) for p in polygons])
    n_hits = masks.sum(axis=0)
    assert (n_hits >= 2).any(), "expected overlapping polygons in the real Intersection A file"
    expected = np.where(n_hits > 0, len(polygons) - 1 - np.argmax(masks[::-1], axis=0), -1)
    np.testing.assert_array_equal(ids, expected)
    overlap = n_hits >= 2
    assert (ids[overlap] == expected[overlap]).all()
    assert (ids[overlap] >= 35).any()


def test_strictly_inside_excludes_edges_and_vertices():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    pts = np.array([[0, 0], [5, 0], [10, 5], [5, 10], [0, 5], [10, 10],  # boundary
                    [5, 5], [1, 1], [9, 9],                                # inside
                    [11, 5], [-1, 5], [5, 11]])                            # outside
    inside = points_strictly_inside(square, pts[:, 0], pts[:, 1])
    assert inside.tolist() == [False] * 6 + [True] * 3 + [False] * 3


def test_slanted_and_concave_polygon_boundaries():
    # a concave "L" with a slanted edge; (4, 2) lies on the slanted edge (0,0)-(8,4)
    poly = np.array([[0, 0], [8, 4], [8, 8], [4, 8], [4, 6], [0, 6]], float)
    pts = np.array([[4, 2], [6, 3], [2, 4], [6, 6], [2, 7], [4, 7], [5, 7], [7, 4], [3, 6]])
    inside = points_strictly_inside(poly, pts[:, 0], pts[:, 1])
    assert inside.tolist() == [False, False, True, True, False, False, True, True, False]


def test_lane_id_truncates_centre_and_handles_nan():
    square = np.array([[0, 0], [10, 0], [10, 10], [0, 10]], float)
    inner = np.array([[2, 2], [6, 2], [6, 6], [2, 6]], float)
    ids = lane_id_at([square, inner], [0.9, 5.0, 6.99, 9.5, np.nan, -0.5], [5, 5, 5, 9.9, 5, 5])
    # 0.9 -> 0 (edge), 5 in inner (last wins), 6.99 -> 6 (inner edge -> square), -0.5 -> 0 (edge)
    assert ids.tolist() == [-1, 1, 0, 0, -1, -1]
    assert ids.dtype == np.int32


def test_plain_numeric_npy_is_accepted(tmp_path):
    path = tmp_path / "plain.npy"
    arr = np.array([[[0, 0], [4, 0], [4, 4]], [[10, 10], [14, 10], [14, 14]]], np.int32)
    np.save(path, arr)
    polygons = load_lane_polygons(path)
    assert len(polygons) == 2
    np.testing.assert_array_equal(polygons[1], arr[1].astype(float))


class _Exploit:
    def __init__(self, func, arg):
        self.func, self.arg = func, arg

    def __reduce__(self):
        return (self.func, (self.arg,))


def _write_malicious_npy(path, payload_obj):
    """A .npy with a valid object-array header whose pickle payload runs code when unpickled."""
    arr = np.empty(2, dtype=object)
    arr[0] = np.zeros((3, 1, 2), np.int32)
    arr[1] = payload_obj
    with open(path, "wb") as fh:
        np.lib.format.write_array(fh, arr, allow_pickle=True)


@pytest.mark.parametrize("kind", ["os.system", "builtins.eval"])
def test_malicious_pickle_is_refused_and_not_executed(tmp_path, kind):
    marker = tmp_path / "pwned"
    bad = tmp_path / "EvilLanes.npy"
    if kind == "os.system":
        _write_malicious_npy(bad, _Exploit(os.system, f"touch {marker}"))
        refused = os.system.__module__  # 'posix' on Linux
    else:
        _write_malicious_npy(bad, _Exploit(eval, f"open({str(marker)!r}, 'w').close()"))
        refused = "builtins.eval"
    with pytest.raises(UserInputError) as err:
        load_lane_polygons(bad)
    assert str(bad) in str(err.value)
    assert refused in str(err.value)
    assert not marker.exists(), "the pickled payload was executed"


def test_pickle_at_top_level_is_refused(tmp_path):
    """A payload that is not even an array (raw pickle after the header) is also refused."""
    marker = tmp_path / "pwned2"
    bad = tmp_path / "Evil2.npy"
    header = {"descr": "|O", "fortran_order": False, "shape": (1,)}
    with open(bad, "wb") as fh:
        np.lib.format.write_array_header_1_0(fh, header)
        fh.write(pickle.dumps(_Exploit(os.system, f"touch {marker}"), protocol=2))
    with pytest.raises(UserInputError, match="refusing to unpickle"):
        load_lane_polygons(bad)
    assert not marker.exists()


def test_not_npy_and_bad_shapes(tmp_path):
    junk = tmp_path / "junk.npy"
    junk.write_bytes(b"hello world, not numpy")
    with pytest.raises(UserInputError, match="not a numpy .npy file"):
        load_lane_polygons(junk)
    bad = tmp_path / "strings.npy"
    arr = np.empty(1, dtype=object)
    arr[0] = np.array(["a", "b"])
    np.save(bad, arr, allow_pickle=True)
    with pytest.raises(UserInputError, match="lane 0"):
        load_lane_polygons(bad)
    missing = tmp_path / "missing.npy"
    with pytest.raises(UserInputError, match="missing.npy"):
        load_lane_polygons(missing)



@pytest.mark.parametrize("name", sorted(LANE_FILES))
def test_raster_lookup_equals_the_point_by_point_rule(name):
    """lane_id_at (through the precomputed raster) = polygon by polygon, last match wins, on
    random pixels of each real lane file plus non-finite and far-away positions."""
    polygons = load_lane_polygons(networks_dir() / "citysim_lanes" / name)
    rng = np.random.default_rng(9)
    X = np.r_[rng.uniform(-50, 5200, 20_000), np.nan, np.inf, -np.inf, 3e9, -0.5, 5.0]
    Y = np.r_[rng.uniform(-50, 2300, 20_000), 10.0, 10.0, 10.0, 10.0, 10.0, np.nan]
    ok = np.isfinite(X) & np.isfinite(Y) & (np.abs(X) < 2**31)
    Xi = np.trunc(np.where(ok, X, 0)).astype(np.int64)
    Yi = np.trunc(np.where(ok, Y, 0)).astype(np.int64)
    want = np.full(len(X), -1, np.int32)
    for lane, poly in enumerate(polygons):
        want[points_strictly_inside(poly, Xi, Yi) & ok] = lane
    got = lane_id_at(polygons, X, Y)
    assert got.dtype == np.int32
    np.testing.assert_array_equal(got, want)
    assert (got >= 0).sum() > 100


def _save_contours(path, polygons):
    arr = np.empty(len(polygons), dtype=object)
    for i, poly in enumerate(polygons):
        arr[i] = np.asarray(poly, np.int64).reshape(-1, 1, 2)
    with open(path, "wb") as fh:
        np.save(fh, arr, allow_pickle=True)
    return path


def test_lane_polygons_are_checked_against_the_frame_and_the_count(tmp_path):
    """Issue 14: a lane file that lies is refused (file and polygon named) before any raster."""
    real = load_lane_polygons(networks_dir() / "citysim_lanes" / "McCulloch@SeminoleLanes.npy")
    frame = (3840, 2160)
    ok = _save_contours(tmp_path / "ok.npy", real)
    assert len(load_lane_polygons(ok, frame_size_px=frame, expected_count=10)) == 10
    with pytest.raises(UserInputError, match=r"few\.npy: 4 lane polygon\(s\), but the "
                                             r"scenario's \[lanes\] count is 10"):
        load_lane_polygons(_save_contours(tmp_path / "few.npy", real[:4]), expected_count=10)
    huge = [*real[:3], np.array([[0, 0], [40_000, 0], [0, 40_000]]), *real[4:]]
    with pytest.raises(UserInputError, match=r"huge\.npy: lane 3 has a vertex at \(40000, 0\)"):
        load_lane_polygons(_save_contours(tmp_path / "huge.npy", huge), frame_size_px=frame)
    far = _save_contours(tmp_path / "far.npy", [p * 10**15 for p in real])
    with pytest.raises(UserInputError, match=r"far\.npy: lane 0 has a vertex"):
        load_lane_polygons(far, frame_size_px=frame)
    assert len(load_lane_polygons(far)) == 10  # unchecked without a frame, as before


def test_lane_raster_is_never_larger_than_the_bound():
    """Polygons spanning more than MAX_RASTER_PIXELS are tested point by point instead."""
    big = [np.array([[0.0, 0.0], [40_000.0, 0.0], [0.0, 40_000.0]])]
    assert lane_raster(big) is None
    assert lane_id_at(big, np.array([10.0, 39_999.0]), np.array([10.0, 39_999.0])).tolist() == [0, -1]
    assert MAX_RASTER_PIXELS >= 2 * 5120 * 2880  # every real site still gets its raster
