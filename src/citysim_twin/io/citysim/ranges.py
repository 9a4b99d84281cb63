"""The physical range of every float column the reader uses: one table, checked on every row.

A value outside its range (a centre at 10⁹ ft, a speed of 10³⁰⁸ mph) would otherwise travel
into fits, grids and rasters sized by the data and exhaust memory. A row with a finite value
outside is reported (file, row, column, value) and dropped with a warning; ``--strict`` (like
every warning) refuses it. Non-finite values are "missing" and dropped by
:func:`~.validate.check_values` already.

With the scenario's frame ``W × H`` [px] and its scale ``k`` [ft/px] (the published
``px_per_m`` or its estimate), the margin ``M = m·max(W, H)`` with
:data:`~citysim_twin.geo.FRAME_MARGIN` ``m = 1`` and :data:`SCALE_SLACK` ``s = 2`` (a
recording's fitted scale may differ from the estimate up to that factor):

==============================  =================================================  ======
column(s)                       valid range                                        unit
==============================  =================================================  ======
carCenterX / carCenterY         −M … W+M  /  −M … H+M                              px
carCenterXft / carCenterYft     the same × k·s                                     ft
boundingBox{1-4}{X,Y}ft         within :data:`MAX_BOX_SIDE_M` of the centre        ft
box length (corners 1→2),       :data:`MIN_BOX_SIDE_M` … :data:`MAX_BOX_SIDE_M`    m
box width (corners 1→4)
speed                           ±:data:`MAX_SPEED_MS` (100 m/s)                    mph
course                          −360 … 720                                         deg
laneId                          −2³¹ … 2³¹−1 (int32)                               —
carCenterLat / carCenterLon     −90 … 90 / −180 … 180 (when present)               deg
==============================  =================================================  ======

A canonical track table read as such (e.g. replay output given to ``conflicts --tracks``) is
checked with the same table in its own units (:func:`canonical_ranges`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import polars as pl

from citysim_twin.geo import frame_bounds_px
from citysim_twin.io.citysim.columns import CORNER_FT_COLUMNS, FIT_LATLON_COLUMNS
from citysim_twin.scenario import Scenario
from citysim_twin.tracks import CORNER_COLUMNS as CANONICAL_CORNERS
from citysim_twin.units import FT_TO_M, MPH_TO_MS

SCALE_SLACK = 2.0
"""Feet positions are bounded with the scenario's ft/px scale times this factor."""
MIN_BOX_SIDE_M = 0.3
MAX_BOX_SIDE_M = 30.0
"""Bounding-box side lengths [m] (a corner lies within MAX_BOX_SIDE_M of the centre per axis)."""
MAX_SPEED_MS = 100.0
COURSE_RANGE_DEG = (-360.0, 720.0)
INT32_RANGE = (-(2.0**31), 2.0**31 - 1)


@dataclass(frozen=True)
class PhysicalRange:
    """One row of the table: ``value`` (of the ``inputs`` columns) must lie in [low, high]."""

    column: str
    """Column named in the report."""
    quantity: str
    """What ``value`` is, when not the column's value itself (e.g. "box length")."""
    low: float
    high: float
    unit: str
    inputs: tuple[str, ...]
    value: pl.Expr

    def outside(self) -> pl.Expr:
        """True where every input is finite and the value is not within [low, high]
        (a value overflowing to ±inf is outside)."""
        finite = pl.all_horizontal([pl.col(c).is_finite() for c in self.inputs])
        v = self.value
        return finite & ~(v.is_finite() & (v >= self.low) & (v <= self.high))

    def extremes(self, index: int) -> list[pl.Expr]:
        """Minimum and maximum of ``value`` (NaN ignored, ±inf kept), named by ``index``: one
        cheap reduction each; only a range they pass needs the row-wise :meth:`outside`."""
        return [self.value.min().alias(f"min:{index}"), self.value.max().alias(f"max:{index}")]

    def passed_by(self, low: float | None, high: float | None) -> bool:
        """Whether extremes ``low``, ``high`` (None: no value) lie inside the range."""
        return not ((low is not None and low < self.low) or (high is not None and high > self.high))

    def describe(self, written: float, value: float) -> str:
        """The warning for one row: ``written`` is the column's value, ``value`` the checked one
        (the same unless :attr:`quantity` says what is derived)."""
        what = f"{written:.6g}: {self.quantity} {value:.6g}" if self.quantity else f"{value:.6g}"
        unit = f" {self.unit}" if self.unit else ""
        return (f"{what} is outside the physical range {self.low:.6g} .. {self.high:.6g}{unit}; "
                "row dropped")


def _plain(column: str, low: float, high: float, unit: str) -> PhysicalRange:
    return PhysicalRange(column, "", low, high, unit, (column,), pl.col(column))


def _side(a: int, b: int, name: str) -> PhysicalRange:
    ax, ay, bx, by = (pl.col(f"boundingBox{i}{c}ft") for i in (a, b) for c in "XY")
    inputs = tuple(f"boundingBox{i}{c}ft" for i in (a, b) for c in "XY")
    length_m = ((ax - bx) ** 2 + (ay - by) ** 2).sqrt() * FT_TO_M
    return PhysicalRange(f"boundingBox{b}Xft", f"{name} (corner {a} to {b})", MIN_BOX_SIDE_M,
                         MAX_BOX_SIDE_M, "m", inputs, length_m)


def physical_ranges(scenario: Scenario, columns: list[str]) -> list[PhysicalRange]:
    """The table of the module docstring for ``scenario``, restricted to ``columns`` present."""
    ft_per_px = scenario.georef.ft_per_px * SCALE_SLACK
    table = []
    for axis, (low, high) in zip("XY", frame_bounds_px(scenario.frame_size_px), strict=True):
        table.append(_plain(f"carCenter{axis}", low, high, "px"))
        table.append(_plain(f"carCenter{axis}ft", low * ft_per_px, high * ft_per_px, "ft"))
    reach_ft = MAX_BOX_SIDE_M / FT_TO_M
    for corner in CORNER_FT_COLUMNS:
        centre = f"carCenter{corner[-3]}ft"
        table.append(PhysicalRange(corner, f"offset from {centre}", -reach_ft, reach_ft, "ft",
                                   (corner, centre), pl.col(corner) - pl.col(centre)))
    table += [_side(1, 2, "box length"), _side(1, 4, "box width"),
              _plain("speed", -MAX_SPEED_MS / MPH_TO_MS, MAX_SPEED_MS / MPH_TO_MS, "mph"),
              _plain("course", *COURSE_RANGE_DEG, "deg"),
              _plain("laneId", *INT32_RANGE, "")]
    lat, lon = FIT_LATLON_COLUMNS
    table += [_plain(lat, -90.0, 90.0, "deg"), _plain(lon, -180.0, 180.0, "deg")]
    return _present(table, columns)


def canonical_ranges(scenario: Scenario, columns: list[str]) -> list[PhysicalRange]:
    """The same table for a canonical track table (site metres, m/s, rad; see
    :mod:`citysim_twin.tracks`): x, y, speed, heading, length, width and the corners."""
    m_per_px = scenario.georef.ft_per_px * SCALE_SLACK * FT_TO_M
    (x_lo, x_hi), (y_lo, y_hi) = frame_bounds_px(scenario.frame_size_px)
    table = [_plain("x", x_lo * m_per_px, x_hi * m_per_px, "m"),
             _plain("y", -y_hi * m_per_px, -y_lo * m_per_px, "m"),  # site y = −image Y
             _plain("speed", -MAX_SPEED_MS, MAX_SPEED_MS, "m/s"),
             _plain("heading", math.radians(COURSE_RANGE_DEG[0]), math.radians(COURSE_RANGE_DEG[1]),
                    "rad"),
             _plain("length", MIN_BOX_SIDE_M, MAX_BOX_SIDE_M, "m"),
             _plain("width", MIN_BOX_SIDE_M, MAX_BOX_SIDE_M, "m")]
    for corner in CANONICAL_CORNERS:
        centre = corner[-1]
        table.append(PhysicalRange(corner, f"offset from {centre}", -MAX_BOX_SIDE_M,
                                   MAX_BOX_SIDE_M, "m", (corner, centre),
                                   pl.col(corner) - pl.col(centre)))
    return _present(table, columns)


def _present(table: list[PhysicalRange], columns: list[str]) -> list[PhysicalRange]:
    """The rows of ``table`` whose inputs are all among ``columns``."""
    present = set(columns)
    return [r for r in table if set(r.inputs) <= present]
