"""CitySim lane polygons (``<Site>Lanes.npy``): safe loading and the official laneId rule.

A CitySim lane file is a 1-D numpy *object* array whose element ``i`` is an OpenCV contour
(int32, shape (N, 1, 2), pixel x, y) for ``laneId = i``. Object arrays are stored with pickle, and
unpickling an untrusted file can run arbitrary code, so :func:`load_lane_polygons` parses the .npy
header itself and unpickles the payload with :class:`NumpyOnlyUnpickler`, which may build numpy
arrays and dtypes and nothing else. Plain numeric .npy arrays need no pickle and are accepted too.

A lane file may lie: :func:`check_lane_polygons` (run by :func:`load_lane_polygons` when given
the scenario's frame and polygon count) refuses a vertex outside the video frame plus
:data:`~citysim_twin.geo.FRAME_MARGIN` and a polygon count other than the scenario's
``[lanes] count``, naming the file and the polygon, before anything is rasterised; and
:func:`lane_raster` never builds a raster larger than :data:`MAX_RASTER_PIXELS`.

:func:`lane_id_at` is the official labelling rule: the integer (truncated) centre pixel is tested
*strictly* inside each polygon in index order and the **last** match wins; −1 when in none.
Boundary pixels (on an edge or a vertex) are not inside, as with ``cv2.pointPolygonTest(...) > 0``.
"""

from __future__ import annotations

import hashlib
import io
import logging
import math
import pickle
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.lib import format as npy_format

try:  # numpy >= 2
    from numpy._core.multiarray import _reconstruct
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core.multiarray import _reconstruct  # type: ignore[no-redef]

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.geo import FRAME_MARGIN, frame_bounds_px
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

MAX_RASTER_PIXELS = 1 << 26
"""Largest :class:`LaneRaster` [pixels] (128 MiB of int16; 6x a 5120x2880 frame); polygons
spanning more are tested point by point."""


def _allowed_globals() -> dict[tuple[str, str], object]:
    """The only globals a lane file may reference: what rebuilds an ndarray and its dtype."""
    allowed: dict[tuple[str, str], object] = {
        ("numpy", "ndarray"): np.ndarray,
        ("numpy", "dtype"): np.dtype,
    }
    for module in ("numpy.core.multiarray", "numpy._core.multiarray"):
        allowed[(module, "_reconstruct")] = _reconstruct
    return allowed


class NumpyOnlyUnpickler(pickle.Unpickler):
    """An unpickler that can rebuild numpy arrays and nothing else.

    Any other global (``os.system``, ``builtins.eval``, ...) is refused with a
    :class:`UserInputError` naming the file and the refused global; nothing is called.
    """

    def __init__(self, file, source: str):
        super().__init__(file)
        self._source = source
        self._allowed = _allowed_globals()

    def find_class(self, module: str, name: str):
        obj = self._allowed.get((module, name))
        if obj is None:
            raise UserInputError(
                f"{self._source}: refusing to unpickle global '{module}.{name}': a lane polygon "
                "file may only contain numpy arrays (is this file from an untrusted source?)"
            )
        return obj

    def persistent_load(self, pid):
        raise UserInputError(f"{self._source}: refusing persistent pickle id {pid!r}")


def safe_load_npy(path: str | Path) -> np.ndarray:
    """Load a .npy file; object arrays are unpickled with :class:`NumpyOnlyUnpickler`."""
    path = Path(path)
    source = display_path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserInputError(f"{source}: cannot read lane file: {exc.strerror or exc}") from None
    fh = io.BytesIO(data)
    try:
        version = npy_format.read_magic(fh)
        if version == (1, 0):
            shape, _fortran, dtype = npy_format.read_array_header_1_0(fh)
        else:
            shape, _fortran, dtype = npy_format.read_array_header_2_0(fh)
    except (ValueError, OSError) as exc:
        raise UserInputError(f"{source}: not a numpy .npy file ({exc})") from None
    if not dtype.hasobject:
        needed = math.prod(shape) * dtype.itemsize
        if needed > len(data) - fh.tell():  # read_array would allocate the header's claim first
            raise UserInputError(f"{source}: damaged .npy array (the header's shape {shape} of "
                                 f"{dtype} needs {needed} bytes; the file holds "
                                 f"{len(data) - fh.tell()} after it)")
        fh.seek(0)
        try:
            return npy_format.read_array(fh, allow_pickle=False)
        except ValueError as exc:
            raise UserInputError(f"{source}: damaged .npy array ({exc})") from None
    try:
        arr = NumpyOnlyUnpickler(fh, source).load()
    except UserInputError:
        raise
    except Exception as exc:  # noqa: BLE001 - a malformed pickle stream can raise anything
        raise UserInputError(f"{source}: damaged pickled lane array ({exc})") from None
    if not isinstance(arr, np.ndarray):
        raise UserInputError(f"{source}: pickle payload is {type(arr).__name__}, not an array")
    if arr.shape != tuple(shape):
        raise UserInputError(f"{source}: payload shape {arr.shape} differs from header {shape}")
    return arr


def _as_polygon(element, source: str, index: int) -> np.ndarray:
    """One contour → (N, 2) float64 pixel x, y."""
    if not isinstance(element, np.ndarray) or element.dtype.kind not in "iuf":
        raise UserInputError(
            f"{source}: lane {index} is {type(element).__name__}"
            f"{'/' + str(element.dtype) if isinstance(element, np.ndarray) else ''}, "
            "expected a numeric array of pixel points"
        )
    if element.size % 2 or element.shape[-1] != 2:
        raise UserInputError(f"{source}: lane {index} has shape {element.shape}, expected (N, 1, 2)")
    poly = np.asarray(element, dtype=np.float64).reshape(-1, 2)
    if len(poly) < 3:
        raise UserInputError(f"{source}: lane {index} has {len(poly)} point(s); a polygon needs 3")
    if not np.isfinite(poly).all():
        raise UserInputError(f"{source}: lane {index} has non-finite coordinates")
    return poly


def check_lane_polygons(polygons: list[np.ndarray], source: str, *,
                        frame_size_px: tuple[int, int] | None = None,
                        expected_count: int | None = None) -> None:
    """Refuse lane polygons that cannot be the scenario's: a count other than
    ``expected_count`` (the scenario's ``[lanes] count``), or a vertex outside the
    ``(width, height)`` frame [px] plus :data:`~citysim_twin.geo.FRAME_MARGIN`.

    Raises :class:`UserInputError` naming ``source`` and the polygon index.
    """
    if expected_count is not None and len(polygons) != expected_count:
        raise UserInputError(
            f"{source}: {len(polygons)} lane polygon(s), but the scenario's [lanes] count is "
            f"{expected_count}: wrong lane file for this site?")
    if frame_size_px is None:
        return
    (x_lo, x_hi), (y_lo, y_hi) = frame_bounds_px(frame_size_px)
    for index, poly in enumerate(polygons):
        outside = ((poly[:, 0] < x_lo) | (poly[:, 0] > x_hi)
                   | (poly[:, 1] < y_lo) | (poly[:, 1] > y_hi))
        if outside.any():
            x, y = poly[int(np.argmax(outside))]
            raise UserInputError(
                f"{source}: lane {index} has a vertex at ({x:.6g}, {y:.6g}) px, outside the "
                f"{frame_size_px[0]}x{frame_size_px[1]} px frame (plus {FRAME_MARGIN:g}x its "
                "larger side on each side): not a lane polygon of this site")


def load_lane_polygons(path: str | Path, *, frame_size_px: tuple[int, int] | None = None,
                       expected_count: int | None = None) -> list[np.ndarray]:
    """Lane polygons of a CitySim ``…Lanes.npy`` file: list index = laneId.

    Each polygon is an (N, 2) float64 array of pixel (x, y), not closed. Accepts the official
    object array of contours, or a plain numeric array shaped (K, N, 2) / (K, N, 1, 2) (K lanes)
    or (N, 2) (one lane). With ``frame_size_px`` / ``expected_count`` the polygons are checked
    (:func:`check_lane_polygons`). Raises :class:`UserInputError` on anything else.
    """
    source = display_path(path)
    arr = safe_load_npy(path)
    if arr.dtype.hasobject:
        if arr.ndim != 1:
            raise UserInputError(f"{source}: object lane array has shape {arr.shape}, expected 1-D")
        elements = list(arr)
    elif arr.ndim == 2:
        elements = [arr]
    elif arr.ndim in (3, 4):
        elements = list(arr)
    else:
        raise UserInputError(f"{source}: lane array has shape {arr.shape}; expected contours")
    polygons = [_as_polygon(e, source, i) for i, e in enumerate(elements)]
    check_lane_polygons(polygons, source, frame_size_px=frame_size_px,
                        expected_count=expected_count)
    log.debug("%s: %d lane polygons", source, len(polygons))
    return polygons


@lru_cache(maxsize=16)
def _cached_lane_polygons(path: str, mtime_ns: int, size: int,
                          frame_size_px: tuple[int, int] | None,
                          expected_count: int | None) -> tuple[np.ndarray, ...]:
    return tuple(load_lane_polygons(path, frame_size_px=frame_size_px,
                                    expected_count=expected_count))


def lane_polygons_cached(path: str | Path, *, frame_size_px: tuple[int, int] | None = None,
                         expected_count: int | None = None) -> list[np.ndarray]:
    """:func:`load_lane_polygons` memoised per (path, mtime, size, checks) within the process."""
    st = Path(path).stat()
    return list(_cached_lane_polygons(str(path), st.st_mtime_ns, st.st_size,
                                      None if frame_size_px is None else tuple(frame_size_px),
                                      expected_count))


def site_lane_polygons(scenario: Scenario) -> list[np.ndarray]:
    """The scenario's lane polygons (memoised), checked against its frame and ``[lanes] count``
    (:func:`check_lane_polygons`); every reader of a site's lane file goes through here."""
    if scenario.lanes_path is None:
        raise UserInputError(f"{scenario.name}: the scenario names no lane polygon file ([lanes] file)")
    return lane_polygons_cached(scenario.lanes_path, frame_size_px=scenario.frame_size_px,
                                expected_count=scenario.lanes.count)


def points_strictly_inside(polygon: np.ndarray, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """Boolean mask: integer points (X, Y) strictly inside ``polygon`` (boundary excluded).

    Even-odd crossing test in exact integer arithmetic when the vertices are integral (CitySim
    contours are); points on an edge or a vertex are outside, like ``cv2.pointPolygonTest > 0``.
    """
    poly = np.asarray(polygon, np.float64)
    integral = bool(np.all(poly == np.round(poly)))
    px = np.asarray(X)
    py = np.asarray(Y)
    inside = np.zeros(px.shape, dtype=bool)
    # points on or outside the bounding box cannot be strictly inside
    cand = (px > poly[:, 0].min()) & (px < poly[:, 0].max())
    cand &= (py > poly[:, 1].min()) & (py < poly[:, 1].max())
    idx = np.flatnonzero(cand)
    if idx.size == 0:
        return inside
    dtype = np.int64 if integral else np.float64
    qx = px[idx].astype(dtype)
    qy = py[idx].astype(dtype)
    verts = poly.astype(dtype)
    odd = np.zeros(idx.size, dtype=bool)
    on_edge = np.zeros(idx.size, dtype=bool)
    n = len(verts)
    for i in range(n):
        x1, y1 = verts[i]
        x2, y2 = verts[(i + 1) % n]
        dx, dy = x2 - x1, y2 - y1
        rx, ry = qx - x1, qy - y1
        cross = dx * ry - dy * rx  # 0 ⇔ collinear with the edge
        on_edge |= (
            (cross == 0)
            & (qx >= min(x1, x2)) & (qx <= max(x1, x2))
            & (qy >= min(y1, y2)) & (qy <= max(y1, y2))
        )
        if dy == 0:
            continue
        straddles = (y1 > qy) != (y2 > qy)
        # point left of the edge's crossing with the horizontal line through it
        left = cross > 0 if dy > 0 else cross < 0
        odd ^= straddles & left
    inside[idx] = odd & ~on_edge
    return inside


def _scanline_mask(poly: np.ndarray) -> tuple[int, int, np.ndarray]:
    """Strict-interior pixels of an integer polygon: (x0, y0, mask[rows, cols]) over its bbox.

    Exact integer scanline: on row y, pixel x is inside when an odd number of edge crossings
    (half-open rule, as in :func:`points_strictly_inside`) lie strictly to its right; pixels on a
    crossing, on a horizontal edge or at a vertex are boundary and excluded.
    """
    v = poly.astype(np.int64)
    x0, y0 = int(v[:, 0].min()), int(v[:, 1].min())
    w, h = int(v[:, 0].max()) - x0 + 1, int(v[:, 1].max()) - y0 + 1
    diff = np.zeros((h, w + 1), np.int8)  # spans of a row are disjoint: running sum is 0 or 1
    x1, y1 = v[:, 0], v[:, 1]
    x2, y2 = np.roll(x1, -1), np.roll(y1, -1)
    rows = np.arange(y0, y0 + h)[:, None]
    dy = y2 - y1
    straddles = ((y1 > rows) != (y2 > rows)) & (dy != 0)  # (h, edges)
    r, e = np.nonzero(straddles)
    # crossing x = num / den exactly, den > 0
    sign = np.sign(dy[e])
    num = (x1[e] * dy[e] + (rows[r, 0] - y1[e]) * (x2[e] - x1[e])) * sign
    den = dy[e] * sign
    order = np.lexsort((num / den, r))
    r, num, den = r[order], num[order], den[order]
    # crossings pair up per row (even count on a closed polygon): spans (c0, c1), (c2, c3), ...
    lo_num, lo_den, hi_num, hi_den, rr = num[0::2], den[0::2], num[1::2], den[1::2], r[0::2]
    lo = lo_num // lo_den + 1 - x0  # smallest integer > lo
    hi = -((-hi_num) // hi_den) - 1 - x0  # largest integer < hi
    ok = hi >= lo
    np.add.at(diff, (rr[ok], lo[ok]), 1)
    np.add.at(diff, (rr[ok], hi[ok] + 1), -1)
    mask = np.cumsum(diff, axis=1, dtype=np.int8)[:, :w].view(bool)
    mask[v[:, 1] - y0, v[:, 0] - x0] = False  # vertices
    for a, b, yy in zip(x1[dy == 0], x2[dy == 0], y1[dy == 0], strict=True):  # horizontal edges
        mask[yy - y0, min(a, b) - x0 : max(a, b) - x0 + 1] = False
    return x0, y0, mask


@dataclass(frozen=True, eq=False)
class LaneRaster:
    """laneId of every integer pixel of the polygons' union bbox (the official rule, precomputed)."""

    x0: int
    y0: int
    labels: np.ndarray  # int16 (rows, cols), −1 outside every polygon

    @classmethod
    def build(cls, polygons: list[np.ndarray]) -> LaneRaster:
        x0, y0, shape = _raster_frame(polygons)
        labels = np.full(shape, -1, np.int16)
        for lane, poly in enumerate(polygons):  # later lanes overwrite: last match wins
            px, py, mask = _scanline_mask(poly)
            view = labels[py - y0 : py - y0 + mask.shape[0], px - x0 : px - x0 + mask.shape[1]]
            view[mask] = lane
        return cls(x0, y0, labels)

    def lookup(self, Xi: np.ndarray, Yi: np.ndarray) -> np.ndarray:
        """laneId (int32) of integer pixels; −1 outside the raster."""
        c, r = Xi - self.x0, Yi - self.y0
        h, w = self.labels.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out = np.full(Xi.shape, -1, np.int32)
        out[ok] = self.labels[r[ok], c[ok]]
        return out

    def label_at(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """laneId (int32) of the truncated pixel positions (X, Y) [px, float]; −1 outside the
        raster or for non-finite positions (NaN and ±inf compare false with every bound)."""
        c = np.trunc(X)
        c -= self.x0
        r = np.trunc(Y)
        r -= self.y0
        h, w = self.labels.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        r *= w
        r += c  # flat pixel index, exact in float64
        index = np.where(ok, r, 0.0).astype(np.intp)
        out = self.labels.ravel()[index].astype(np.int32)
        out[~ok] = -1
        return out


_RASTERS: dict[str, LaneRaster] = {}
"""Rasters built in this process, keyed on a hash of their polygons."""


def lane_raster(polygons: list[np.ndarray]) -> LaneRaster | None:
    """The :class:`LaneRaster` of integer polygons (None when a vertex is fractional).

    Built in the process (tens of milliseconds for a real lane file) and memoised there.
    """
    if not all(np.all(p == np.round(p)) for p in polygons) or len(polygons) > 32767:
        return None
    vertices = np.concatenate(polygons) if polygons else np.zeros((1, 2))
    span = vertices.max(axis=0) - vertices.min(axis=0) + 1  # float: no int64 overflow
    if float(span[0]) * float(span[1]) > MAX_RASTER_PIXELS:
        return None
    h = hashlib.sha256()
    for p in polygons:
        h.update(np.ascontiguousarray(p, np.float64).tobytes() + b"|")
    key = h.hexdigest()
    if key not in _RASTERS:
        _RASTERS[key] = LaneRaster.build(polygons)
    return _RASTERS[key]


def _raster_frame(polygons: list[np.ndarray]) -> tuple[int, int, tuple[int, int]]:
    """Origin (x0, y0) and (rows, cols) of the raster of ``polygons``: their union bbox."""
    allv = np.concatenate(polygons).astype(np.int64)
    x0, y0 = int(allv[:, 0].min()), int(allv[:, 1].min())
    return x0, y0, (int(allv[:, 1].max()) - y0 + 1, int(allv[:, 0].max()) - x0 + 1)


def lane_id_at(polygons: list[np.ndarray], X_px, Y_px) -> np.ndarray:
    """Official CitySim laneId of centre pixels (X_px, Y_px): int32 array, −1 outside all lanes.

    The centre is truncated to integers (``int()``), tested strictly inside each polygon in order;
    the last match wins. Non-finite positions get −1. Integer polygons (CitySim's) are looked up
    in a precomputed :class:`LaneRaster` (same rule, exact); others are tested point by point.
    """
    X = np.asarray(X_px, np.float64)
    Y = np.asarray(Y_px, np.float64)
    if not polygons:
        return np.full(X.shape, -1, dtype=np.int32)
    raster = lane_raster(polygons)
    if raster is not None:
        return raster.label_at(X, Y)
    ok = np.isfinite(X) & np.isfinite(Y) & (np.abs(X) < 2**31) & (np.abs(Y) < 2**31)
    Xi = np.where(ok, np.trunc(np.where(ok, X, 0.0)), 0).astype(np.int64)
    Yi = np.where(ok, np.trunc(np.where(ok, Y, 0.0)), 0).astype(np.int64)
    out = np.full(X.shape, -1, dtype=np.int32)
    for lane, poly in enumerate(polygons):
        hit = points_strictly_inside(poly, Xi, Yi) & ok
        out[hit] = lane
    return out
