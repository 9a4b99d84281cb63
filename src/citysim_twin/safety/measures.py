"""Surrogate safety measures between pairs of vehicles, vectorised over pairs (numpy).

Vehicles are rotated rectangles (centre, heading [rad], half-length, half-width [m]) moving with
constant velocity [m/s] and constant heading. Every function takes equal-length 1-D arrays, one
element per pair, and returns arrays.

* :func:`box_ttc` — exact time to collision of two rectangles: a separating-axis *interval* test.
  On each of the four box axes the projections overlap during one time interval; the boxes
  overlap exactly while all four intervals do (separating-axis theorem for convex polygons under
  translation), so TTC is the start of the intersection of the intervals. Boxes that already
  overlap are *flagged* (``overlap`` True, TTC NaN) instead of getting a tiny TTC.
* :func:`centre_ttc` — the centre-point baseline: centre distance / closing speed.
* :func:`drac` — deceleration rate to avoid the crash [m/s²] = relative speed / (2·TTC), i.e.
  (closing speed)² / (2·gap) with gap = closing speed · TTC.
* :func:`boxes_overlap` — static overlap test (the t = 0 case of :func:`box_ttc`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Boxes:
    """Poses of n boxes: centre x, y [m], heading [rad], half length/width [m], velocity [m/s].

    Build with :meth:`from_pose`; ``vx``/``vy`` default to speed along the heading.
    """

    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    half_length: np.ndarray
    half_width: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    cos: np.ndarray  # cos(heading), precomputed once per box
    sin: np.ndarray

    @classmethod
    def from_pose(cls, x, y, heading, speed, length, width, vx=None, vy=None) -> Boxes:
        x, y, heading, speed = (np.asarray(a, np.float64) for a in (x, y, heading, speed))
        if vx is None:
            vx, vy = speed * np.cos(heading), speed * np.sin(heading)
        return cls(
            x=x, y=y, heading=heading,
            half_length=np.asarray(length, np.float64) / 2.0,
            half_width=np.asarray(width, np.float64) / 2.0,
            vx=np.asarray(vx, np.float64), vy=np.asarray(vy, np.float64),
            cos=np.cos(heading), sin=np.sin(heading),
        )

    def take(self, idx: np.ndarray) -> Boxes:
        """The boxes at positions ``idx`` (fancy indexing)."""
        return Boxes(*(getattr(self, f)[idx] for f in self.__dataclass_fields__))


def _axis_intervals(s, w, radius, t_lo, t_hi):
    """Narrow [t_lo, t_hi] to the times when |s + w·t| ≤ radius on one axis (in place).

    A zero relative speed gives 1/w = ±inf, so the bounds become ±inf with the right signs
    (always / never overlapping on this axis); exactly touching (|s| = radius) gives NaN, which
    reads as "no contact".
    """
    inv = 1.0 / w
    a = (-radius - s) * inv
    b = (radius - s) * inv
    np.maximum(t_lo, np.minimum(a, b), out=t_lo)
    np.minimum(t_hi, np.maximum(a, b), out=t_hi)


_CHUNK = 1 << 15  # pairs per block: keeps the temporaries in cache


def contact_interval(a: Boxes, b: Boxes) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] (relative to now) during which the constant-velocity boxes overlap.

    Returns ``(t_enter, t_leave)``; the boxes overlap for t in [t_enter, t_leave] when
    t_enter ≤ t_leave (either may be ±inf; past times are negative).
    """
    n = len(a.x)
    t_lo, t_hi = np.empty(n), np.empty(n)
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        for start in range(0, n, _CHUNK):
            sl = slice(start, start + _CHUNK)
            t_lo[sl], t_hi[sl] = _contact_interval_block(a, b, sl)
    return t_lo, t_hi


def _contact_interval_block(a: Boxes, b: Boxes, sl: slice):
    ca, sa, cb, sb = a.cos[sl], a.sin[sl], b.cos[sl], b.sin[sl]
    cd = np.abs(ca * cb + sa * sb)  # |cos(hB − hA)|
    sd = np.abs(sb * ca - cb * sa)  # |sin(hB − hA)|
    la, wa, lb, wb = a.half_length[sl], a.half_width[sl], b.half_length[sl], b.half_width[sl]
    dx, dy = b.x[sl] - a.x[sl], b.y[sl] - a.y[sl]
    wx, wy = b.vx[sl] - a.vx[sl], b.vy[sl] - a.vy[sl]
    t_lo = np.full(dx.shape, -np.inf)
    t_hi = np.full(dx.shape, np.inf)
    # axes: A forward, A right, B forward, B right; radius = sum of both boxes' projections
    _axis_intervals(dx * ca + dy * sa, wx * ca + wy * sa, la + lb * cd + wb * sd, t_lo, t_hi)
    _axis_intervals(dx * sa - dy * ca, wx * sa - wy * ca, wa + lb * sd + wb * cd, t_lo, t_hi)
    _axis_intervals(dx * cb + dy * sb, wx * cb + wy * sb, lb + la * cd + wa * sd, t_lo, t_hi)
    _axis_intervals(dx * sb - dy * cb, wx * sb - wy * cb, wb + la * sd + wa * cd, t_lo, t_hi)
    return t_lo, t_hi


def box_ttc(a: Boxes, b: Boxes, horizon: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
    """Exact TTC [s] of rotated boxes under constant velocity, and the overlap flag.

    Returns ``(ttc, overlap)``: ``ttc`` is the first contact time in [0, horizon], ``inf`` when
    the boxes do not touch within the horizon, ``NaN`` where they overlap now (``overlap`` True).
    """
    t_lo, t_hi = contact_interval(a, b)
    hit = (t_lo <= t_hi) & (t_hi >= 0.0)
    overlap = hit & (t_lo < 0.0)
    ttc = np.where(hit & ~overlap & (t_lo <= horizon), t_lo, np.inf)
    ttc[overlap] = np.nan
    return ttc, overlap


def boxes_overlap(a: Boxes, b: Boxes) -> np.ndarray:
    """True where the two boxes overlap now (touching counts as overlap)."""
    t_lo, t_hi = contact_interval(a, b)
    return (t_lo <= 0.0) & (t_hi >= 0.0)


def centre_ttc(a: Boxes, b: Boxes, horizon: float = np.inf) -> np.ndarray:
    """Centre-point TTC [s]: centre distance / closing speed (``inf`` when not closing).

    The closing speed is the rate at which the centre distance shrinks, −d|d|/dt.
    """
    dx, dy = b.x - a.x, b.y - a.y
    wx, wy = b.vx - a.vx, b.vy - a.vy
    dist2 = dx * dx + dy * dy
    closing_times_dist = -(dx * wx + dy * wy)  # = closing speed · distance
    with np.errstate(divide="ignore", invalid="ignore"):
        ttc = np.where(closing_times_dist > 0.0, dist2 / closing_times_dist, np.inf)
    ttc[ttc > horizon] = np.inf
    return ttc


def relative_speed(a: Boxes, b: Boxes) -> np.ndarray:
    """|v_B − v_A| [m/s]."""
    return np.hypot(b.vx - a.vx, b.vy - a.vy)


def drac(a: Boxes, b: Boxes, ttc: np.ndarray) -> np.ndarray:
    """Deceleration rate to avoid the crash [m/s²] = |v_rel| / (2·TTC); 0 where TTC is inf/NaN."""
    ttc = np.asarray(ttc, np.float64)
    ok = np.isfinite(ttc) & (ttc > 0.0)
    out = np.zeros(ttc.shape)
    out[ok] = relative_speed(a, b)[ok] / (2.0 * ttc[ok])
    return out


def heading_difference_deg(h1: np.ndarray, h2: np.ndarray) -> np.ndarray:
    """Absolute heading difference [deg] in [0, 180]."""
    d = np.abs(np.mod(np.asarray(h2, float) - np.asarray(h1, float) + np.pi, 2 * np.pi) - np.pi)
    return np.degrees(d)
