"""Georeference: pixel ↔ feet ↔ site metres ↔ local transverse Mercator ↔ WGS84 ↔ SUMO net.

Frames (all arrays are float64, vectorised, shape (...,)):

* **pixel** — image frame, origin top-left, X right, Y *down* [px].
* **feet** — CitySim ``…ft`` columns: pixel × ``ft_per_px``; same (left-handed) axes [ft].
* **site** — the canonical track frame: ``x = Xft·0.3048``, ``y = −Yft·0.3048`` [m]; right-handed,
  origin at the image's top-left corner, +x along image +X.
* **local** — transverse Mercator centred on the site origin (east, north) [m]; see :attr:`proj4`.
  ``[E, N] = scale · R(rotation) · [x, y] + [tx, ty]``.
* **WGS84** — lon/lat [deg] (pyproj, ``always_xy=True``: lon first).
* **sumo** — SUMO network coordinates: local + ``net_offset`` (the net's ``<location netOffset>``).

Angles: site heading [rad, 0 = +x, counter-clockwise]; compass bearing [deg, 0 = north, clockwise],
which is also SUMO's vehicle angle convention (grid north = true north at the tmerc centre).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from pyproj import Transformer

from citysim_twin.units import FT_TO_M

FT_TO_SITE: tuple[float, float] = (FT_TO_M, -FT_TO_M)
"""Factors CitySim feet (X right, Y down) → site metres (x right, y up): x = kx·X, y = ky·Y."""

FRAME_MARGIN = 1.0
"""Positions and lane polygons may lie this fraction of the video frame's larger side outside
the frame, on every side [-]; farther is not a physical position (the readers' range checks)."""

ArrayLike = np.ndarray | float


def frame_bounds_px(frame_size_px: tuple[int, int]) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (y_min, y_max)) [px] of a ``(width, height)`` frame plus
    :data:`FRAME_MARGIN` times its larger side on every side."""
    width, height = frame_size_px
    margin = FRAME_MARGIN * max(width, height)
    return (-margin, width + margin), (-margin, height + margin)


def tmerc_proj4(lat0: float, lon0: float) -> str:
    """PROJ string of the local transverse Mercator centred on (lat0, lon0) [deg]."""
    return (
        f"+proj=tmerc +lat_0={lat0:.9f} +lon_0={lon0:.9f} +k=1 +x_0=0 +y_0=0 "
        "+ellps=WGS84 +towgs84=0,0,0,0,0,0,0 +units=m +no_defs"
    )


@dataclass(frozen=True)
class GeorefFit:
    """Quality of a fitted transform: residuals [m] (or [ft/px] ratio spread for scale fits)."""

    n_points: int
    rms_m: float
    max_m: float


@dataclass(frozen=True)
class Georeference:
    """All coordinate transforms for one site (or one recording of it).

    ``origin_lat``/``origin_lon`` [deg] centre the local tmerc; ``ft_per_px`` is CitySim's constant
    k; ``rotation_rad`` is the counter-clockwise angle from local east to site +x; ``scale`` the
    similarity scale (1 for the approximate georeference); ``translation_m`` = local E/N of the
    site-frame origin; ``net_offset`` = SUMO net coordinates minus local coordinates [m].
    ``approximate`` says whether this came from the scenario's estimate rather than a data fit.
    """

    origin_lat: float
    origin_lon: float
    ft_per_px: float
    rotation_rad: float
    translation_m: tuple[float, float]
    scale: float = 1.0
    net_offset: tuple[float, float] = (0.0, 0.0)
    approximate: bool = True
    fit: GeorefFit | None = None
    scale_fit: GeorefFit | None = field(default=None, compare=False)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_anchor(
        cls,
        *,
        origin_lat: float,
        origin_lon: float,
        px_per_m: float,
        image_x_bearing_deg: float,
        anchor_px: tuple[float, float],
        approximate: bool = True,
    ) -> Georeference:
        """Georeference from an anchor pixel that sits at (origin_lat, origin_lon).

        ``px_per_m`` [px/m]; ``image_x_bearing_deg`` = compass bearing of image +X [deg].
        """
        ft_per_px = 1.0 / (px_per_m * FT_TO_M)
        rotation = math.radians(90.0 - image_x_bearing_deg)
        ax = anchor_px[0] * ft_per_px * FT_TO_M
        ay = -anchor_px[1] * ft_per_px * FT_TO_M
        c, s = math.cos(rotation), math.sin(rotation)
        translation = (-(c * ax - s * ay), -(s * ax + c * ay))
        return cls(
            origin_lat=origin_lat,
            origin_lon=origin_lon,
            ft_per_px=ft_per_px,
            rotation_rad=rotation,
            translation_m=translation,
            approximate=approximate,
        )

    def with_net_offset(self, net_offset: tuple[float, float]) -> Georeference:
        """Same georeference, with SUMO net coordinates = local + ``net_offset``."""
        return replace(self, net_offset=(float(net_offset[0]), float(net_offset[1])))

    def with_ft_per_px(self, ft_per_px: float, fit: GeorefFit | None = None) -> Georeference:
        """Same georeference with a (fitted) pixel scale [ft/px]."""
        return replace(self, ft_per_px=float(ft_per_px), scale_fit=fit)

    # ---- properties ---------------------------------------------------------------------
    @property
    def px_per_m(self) -> float:
        """Image scale [px/m]."""
        return 1.0 / (self.ft_per_px * FT_TO_M)

    @property
    def proj4(self) -> str:
        """PROJ string of the local transverse Mercator (for netconvert ``--proj``)."""
        return tmerc_proj4(self.origin_lat, self.origin_lon)

    @property
    def image_x_bearing_deg(self) -> float:
        """Compass bearing of image +X [deg, 0 = north, clockwise]."""
        return (90.0 - math.degrees(self.rotation_rad)) % 360.0

    @cached_property
    def _to_wgs84(self) -> Transformer:
        return Transformer.from_crs(self.proj4, "EPSG:4326", always_xy=True)

    @cached_property
    def _from_wgs84(self) -> Transformer:
        return Transformer.from_crs("EPSG:4326", self.proj4, always_xy=True)

    # ---- pixel ↔ feet ↔ site ------------------------------------------------------------
    def px_to_ft(self, X: ArrayLike, Y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(X, float) * self.ft_per_px, np.asarray(Y, float) * self.ft_per_px

    def ft_to_px(self, Xft: ArrayLike, Yft: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(Xft, float) / self.ft_per_px, np.asarray(Yft, float) / self.ft_per_px

    @staticmethod
    def ft_to_site(
        Xft: ArrayLike, Yft: ArrayLike, *, inplace: bool = False
    ) -> tuple[np.ndarray, np.ndarray]:
        """CitySim feet (Y down) → site metres (y up).

        ``inplace=True`` overwrites float64 input arrays (no new memory: for 10⁶-row readers).
        """
        kx, ky = FT_TO_SITE
        if inplace:
            Xft, Yft = np.asarray(Xft, float), np.asarray(Yft, float)
            np.multiply(Xft, kx, out=Xft)
            np.multiply(Yft, ky, out=Yft)
            return Xft, Yft
        return np.asarray(Xft, float) * kx, np.asarray(Yft, float) * ky

    @staticmethod
    def site_to_ft(x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(x, float) / FT_TO_M, np.asarray(y, float) / -FT_TO_M

    def px_to_site(self, X: ArrayLike, Y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.ft_to_site(*self.px_to_ft(X, Y))

    def site_to_px(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.ft_to_px(*self.site_to_ft(x, y))

    # ---- site ↔ local ↔ WGS84 ↔ sumo ----------------------------------------------------
    def site_to_local(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        c, s = math.cos(self.rotation_rad) * self.scale, math.sin(self.rotation_rad) * self.scale
        return c * x - s * y + self.translation_m[0], s * x + c * y + self.translation_m[1]

    def local_to_site(self, e: ArrayLike, n: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        de = np.asarray(e, float) - self.translation_m[0]
        dn = np.asarray(n, float) - self.translation_m[1]
        c, s = math.cos(self.rotation_rad) / self.scale, math.sin(self.rotation_rad) / self.scale
        return c * de + s * dn, -s * de + c * dn

    def local_to_wgs84(self, e: ArrayLike, n: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Local tmerc [m] → (lon, lat) [deg]."""
        lon, lat = self._to_wgs84.transform(np.asarray(e, float), np.asarray(n, float))
        return np.asarray(lon), np.asarray(lat)

    def wgs84_to_local(self, lon: ArrayLike, lat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        e, n = self._from_wgs84.transform(np.asarray(lon, float), np.asarray(lat, float))
        return np.asarray(e), np.asarray(n)

    def site_to_wgs84(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Site metres → (lon, lat) [deg]."""
        return self.local_to_wgs84(*self.site_to_local(x, y))

    def wgs84_to_site(self, lon: ArrayLike, lat: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.local_to_site(*self.wgs84_to_local(lon, lat))

    def local_to_sumo(self, e: ArrayLike, n: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(e, float) + self.net_offset[0], np.asarray(n, float) + self.net_offset[1]

    def sumo_to_local(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(x, float) - self.net_offset[0], np.asarray(y, float) - self.net_offset[1]

    def site_to_sumo(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.local_to_sumo(*self.site_to_local(x, y))

    def sumo_to_site(self, x: ArrayLike, y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        return self.local_to_site(*self.sumo_to_local(x, y))

    # ---- angles -------------------------------------------------------------------------
    def site_heading_to_bearing(self, heading_rad: ArrayLike) -> np.ndarray:
        """Site heading [rad, CCW from +x] → compass bearing / SUMO angle [deg, 0 = N, CW]."""
        return np.mod(90.0 - np.degrees(np.asarray(heading_rad, float) + self.rotation_rad), 360.0)

    def bearing_to_site_heading(self, bearing_deg: ArrayLike) -> np.ndarray:
        """Compass bearing / SUMO angle [deg] → site heading [rad] in (−π, π]."""
        h = np.radians(90.0 - np.asarray(bearing_deg, float)) - self.rotation_rad
        return wrap_angle(h)

    # ---- fitting ------------------------------------------------------------------------
    def fitted_to_wgs84(
        self, x: np.ndarray, y: np.ndarray, lon: np.ndarray, lat: np.ndarray
    ) -> Georeference:
        """A copy whose similarity transform site → local is least-squares fitted to points.

        ``x, y`` site metres of points whose WGS84 position is ``lon, lat`` [deg]. The tmerc origin
        stays the scenario's; residuals [m] are kept in :attr:`fit`; ``approximate`` becomes False.
        """
        x, y, lon, lat = (np.asarray(a, float).ravel() for a in (x, y, lon, lat))
        ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(lon) & np.isfinite(lat)
        x, y, lon, lat = x[ok], y[ok], lon[ok], lat[ok]
        if len(x) < 2:
            raise ValueError("at least two finite points are needed to fit a georeference")
        e, n = self.wgs84_to_local(lon, lat)
        scale, rotation, (tx, ty) = fit_similarity(np.c_[x, y], np.c_[e, n])
        fitted = replace(
            self, scale=scale, rotation_rad=rotation, translation_m=(tx, ty), approximate=False
        )
        pe, pn = fitted.site_to_local(x, y)
        err = np.hypot(pe - e, pn - n)
        return replace(
            fitted,
            fit=GeorefFit(
                n_points=len(x), rms_m=float(np.sqrt(np.mean(err**2))), max_m=float(err.max())
            ),
        )

    def describe(self) -> dict:
        """JSON-friendly summary (for reports and provenance)."""
        out = {
            "approximate": self.approximate,
            "origin_lat": self.origin_lat,
            "origin_lon": self.origin_lon,
            "proj4": self.proj4,
            "px_per_m": self.px_per_m,
            "ft_per_px": self.ft_per_px,
            "image_x_bearing_deg": self.image_x_bearing_deg,
            "scale": self.scale,
            "translation_m": list(self.translation_m),
            "net_offset": list(self.net_offset),
        }
        if self.fit is not None:
            out["wgs84_fit"] = {
                "points": self.fit.n_points,
                "rms_m": self.fit.rms_m,
                "max_m": self.fit.max_m,
            }
        if self.scale_fit is not None:
            out["pixel_scale_fit"] = {
                "points": self.scale_fit.n_points,
                "rms_m": self.scale_fit.rms_m,
                "max_m": self.scale_fit.max_m,
            }
        return out


def wrap_angle(a: ArrayLike) -> np.ndarray:
    """Wrap angles [rad] into (−π, π]."""
    a = np.asarray(a, float)
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def course_to_heading(course_deg: ArrayLike, *, inplace: bool = False) -> np.ndarray:
    """CitySim ``course`` [deg, from image +X towards image +Y, clockwise on screen] → site
    heading [rad, 0 = +x, counter-clockwise] in (−π, π]. The y flip turns clockwise into −.

    ``inplace=True`` overwrites a float64 input array (same values as the default).
    """
    if not inplace:
        return wrap_angle(-np.radians(np.asarray(course_deg, float)))
    a = np.asarray(course_deg, float)
    np.radians(a, out=a)
    np.negative(a, out=a)
    # wrap_angle in place: π − mod(π − a, 2π)
    np.subtract(np.pi, a, out=a)
    np.mod(a, 2.0 * np.pi, out=a)
    np.subtract(np.pi, a, out=a)
    return a


def heading_to_course(heading_rad: ArrayLike) -> np.ndarray:
    """Site heading [rad] → CitySim ``course`` [deg] in [0, 360)."""
    course = np.mod(-np.degrees(np.asarray(heading_rad, float)), 360.0)
    return np.where(course >= 360.0, 0.0, course)  # mod of a tiny negative rounds to 360


def fit_similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, float, tuple[float, float]]:
    """Least-squares 2D similarity dst ≈ s·R(θ)·src + t (Umeyama). Returns (s, θ [rad], t)."""
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - mu_s, dst - mu_d
    # complex-number form: b ≈ z·a with z = s·e^{iθ}
    za = a[:, 0] + 1j * a[:, 1]
    zb = b[:, 0] + 1j * b[:, 1]
    denom = np.vdot(za, za).real
    if denom <= 0:
        raise ValueError("points for the similarity fit are all identical")
    z = np.vdot(za, zb) / denom
    s, theta = abs(z), math.atan2(z.imag, z.real)
    c, sn = math.cos(theta) * s, math.sin(theta) * s
    t = (mu_d[0] - (c * mu_s[0] - sn * mu_s[1]), mu_d[1] - (sn * mu_s[0] + c * mu_s[1]))
    return float(s), float(theta), (float(t[0]), float(t[1]))


def fit_ft_per_px(px: np.ndarray, ft: np.ndarray) -> tuple[float, GeorefFit]:
    """CitySim's constant k = ft/px fitted as the median ratio; residual in metres of position."""
    px = np.asarray(px, float).ravel()
    ft = np.asarray(ft, float).ravel()
    ok = np.isfinite(px) & np.isfinite(ft) & (np.abs(px) > 1.0)
    if not ok.any():
        raise ValueError("no usable pixel/feet pairs to fit the pixel scale")
    k = float(np.median(ft[ok] / px[ok]))
    res = np.abs(px[ok] * k - ft[ok]) * FT_TO_M
    return k, GeorefFit(
        n_points=int(ok.sum()), rms_m=float(np.sqrt(np.mean(res**2))), max_m=float(res.max())
    )
