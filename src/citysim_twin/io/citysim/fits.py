"""Georeference fits from the data: the pixel scale [ft/px] of each file and, when the centre
Lat/Lon are present, the WGS84 similarity transform, pooled over all files of a read.

Each file's fits run on an even sample of its rows (:data:`SCALE_SAMPLE` rows for the scale,
:data:`FIT_SAMPLE` points for WGS84), in file order; the pooled georeference is the scenario's
with the median pixel scale of the files and one WGS84 fit on all files' samples.
"""

from __future__ import annotations

import logging

import numpy as np
import polars as pl

from citysim_twin.errors import Problem
from citysim_twin.geo import FT_TO_SITE, Georeference, GeorefFit, fit_ft_per_px
from citysim_twin.io.citysim.columns import FIT_LATLON_COLUMNS
from citysim_twin.io.citysim.report import GEOREF_ESTIMATE, GEOREF_FITTED, FileReport
from citysim_twin.scenario import Scenario

FIT_SAMPLE = 20_000
"""Points (evenly strided) used for the WGS84 fit of one file."""
SCALE_SAMPLE = 100_000
"""Rows (evenly strided) used for the pixel-scale fit of one file."""
MAX_LATITUDE_DEG = 90.0
MAX_LONGITUDE_DEG = 180.0
_KEPT = "__kept"

log = logging.getLogger(__name__)


def sample_stride(rows: int, target: int) -> int:
    """Row stride that samples about ``target`` of ``rows`` rows (rows 0, s, 2s, ...)."""
    return max(1, rows // max(1, target))


def fit_pixel_scale(kept: pl.DataFrame, report: FileReport, warnings: list[Problem],
                    source: str) -> None:
    """Fit ``report.ft_per_px`` (and its residuals) on every k-th kept row, in file order;
    a warning instead when the data give no usable pixel/feet pair."""
    every = max(1, kept.height // SCALE_SAMPLE)
    pick = kept.select("carCenterX", "carCenterY", "carCenterXft", "carCenterYft").gather_every(every)
    x, y, xft, yft = (pick.get_column(c).to_numpy() for c in pick.columns)
    try:
        report.ft_per_px, report.scale_fit = fit_ft_per_px(np.r_[x, y], np.r_[xft, yft])
    except ValueError as exc:
        warnings.append(Problem(source, f"pixel scale not fitted: {exc}", column="carCenterX"))


def latlon_sample(frame: pl.DataFrame, keep: pl.Expr | None, warnings: list[Problem],
                  source: str) -> np.ndarray | None:
    """(n, 4) site x, y [m] and lon, lat [deg] of the kept rows with usable Lat/Lon among file
    rows 0, s, 2s, … (``s = sample_stride(rows, FIT_SAMPLE)``); None without Lat/Lon columns or
    (with a warning) when fewer than two points are usable."""
    if not all(c in frame.columns for c in FIT_LATLON_COLUMNS):
        return None
    kept = pl.lit(True) if keep is None else keep
    sampled = (frame.select("carCenterXft", "carCenterYft", *FIT_LATLON_COLUMNS, kept.alias(_KEPT))
               .gather_every(sample_stride(frame.height, FIT_SAMPLE)))
    lat = sampled.get_column("carCenterLat").to_numpy()
    lon = sampled.get_column("carCenterLon").to_numpy()
    ok = (np.isfinite(lat) & np.isfinite(lon)
          & (np.abs(lat) <= MAX_LATITUDE_DEG) & (np.abs(lon) <= MAX_LONGITUDE_DEG))
    ok &= (lat != 0) | (lon != 0)  # 0, 0: no position
    ok &= sampled.get_column(_KEPT).to_numpy()
    if ok.sum() < 2:
        warnings.append(Problem(source, "Lat/Lon present but unusable; approximate "
                                "georeference kept", column="carCenterLat"))
        return None
    kx, ky = FT_TO_SITE  # the same products as the converted site coordinates
    x = sampled.get_column("carCenterXft").to_numpy()[ok] * kx
    y = sampled.get_column("carCenterYft").to_numpy()[ok] * ky
    return np.c_[x, y, lon[ok], lat[ok]]


def fit_wgs84(sample: np.ndarray, scenario: Scenario, report: FileReport, warnings: list[Problem],
              source: str) -> None:
    """Fit one file's WGS84 transform on its sample (kept in ``report.fit_sample`` for the
    pooled fit); a warning when the points do not determine one."""
    report.fit_sample = sample
    try:
        report.wgs84_fit = scenario.georef.fitted_to_wgs84(*sample.T).fit
    except ValueError as exc:
        warnings.append(Problem(source, f"georeference not fitted: {exc}", column="carCenterLat"))


def combined_georef(scenario: Scenario, reports: list[FileReport]
                    ) -> tuple[Georeference, float | None, str]:
    """Scenario georeference with the pooled pixel scale and (when Lat/Lon) WGS84 fit, the
    pooled scale [ft/px] (None: none fitted) and the georeference's source."""
    georef = scenario.georef
    samples = [r.fit_sample for r in reports if r.fit_sample is not None]
    if samples:  # fit on the scenario's georef first: it holds the cached pyproj transformer
        s = np.concatenate(samples)
        try:
            georef = georef.fitted_to_wgs84(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
        except ValueError as exc:  # e.g. one stationary car: each file warned already
            log.debug("georeference not fitted from the data (%s); scenario estimate kept", exc)
            samples = []
    scales: list[tuple[float, GeorefFit]] = [
        (r.ft_per_px, r.scale_fit) for r in reports if r.ft_per_px and r.scale_fit is not None
    ]
    ft_per_px = None
    if scales:
        ft_per_px = float(np.median([k for k, _ in scales]))
        worst = max((f for _, f in scales), key=lambda f: f.max_m)
        georef = georef.with_ft_per_px(ft_per_px, worst)
    source = GEOREF_FITTED if samples or scales else GEOREF_ESTIMATE
    return georef, ft_per_px, source
