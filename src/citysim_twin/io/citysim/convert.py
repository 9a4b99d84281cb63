"""One parsed CitySim file → the canonical track table of one segment, and its report.

Rows are put in (carId, frameNum) order by one stable sort (an int64 key computed by polars,
sorted and gathered column by column by numpy); then numpy converts (:mod:`citysim_twin.units`,
:mod:`citysim_twin.geo`): feet → site metres with y flipped and mph → m/s
(:data:`~.columns.SITE_SCALE`), ``course`` [deg] → heading [rad], length and width [m] =
per-vehicle medians of the box's side lengths. Duplicate (carId, frameNum) rows are dropped by the
rule of :mod:`.duplicates`; a vehicle is cut into several tracks at a gap a straight line would
not bridge faithfully (:mod:`.gaps`). The file's laneId is kept and compared with the
official polygon test (:func:`citysim_twin.io.lanes.lane_id_at`).
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import polars as pl

from citysim_twin.errors import DataValidationError, Problem
from citysim_twin.geo import course_to_heading
from citysim_twin.io.citysim.columns import (
    COURSE_FROM,
    FROM_POSITIONS,
    FT_FROM_PIXEL,
    SITE_SCALE,
    USED_COLUMNS,
)
from citysim_twin.io.citysim.duplicates import drop_duplicates
from citysim_twin.io.citysim.fits import fit_pixel_scale, fit_wgs84, latlon_sample
from citysim_twin.io.citysim.gaps import PIECE_STRIDE, cut_at_gaps
from citysim_twin.io.citysim.ranges import physical_ranges
from citysim_twin.io.citysim.report import FileReport
from citysim_twin.io.citysim.validate import check_order, check_values
from citysim_twin.io.lanes import lane_id_at
from citysim_twin.scenario import Scenario

LANE_EXAMPLES = 5
"""laneId disagreements listed with their row after the summary line."""
MIN_LANE_AGREEMENT = 0.90
"""Least share of a file's rows whose laneId the polygon test confirms; below it the file was
labelled with other polygons (e.g. a release with 36 ids at Intersection A) and its ``lane_id``
becomes the polygon test's, the index into the site's lane file every later step uses."""
FRAME_BITS = 31
"""frameNum < 2³¹ (checked), so carId·2³¹ + frameNum is a unique int64 sort key."""


def convert(frame: pl.DataFrame, source: str, scenario: Scenario, polygons: list[np.ndarray] | None
            ) -> tuple[pd.DataFrame, FileReport]:
    """Parsed float columns of one file → (canonical table for segment 0, FileReport).

    Raises :class:`DataValidationError` on errors; warnings go to ``report.warnings``.
    """
    report = FileReport(path=source, segment=0, rows=frame.height)
    warnings = report.warnings
    frame, derived = derive_missing(frame, scenario)
    keep = check_values(frame, source, warnings, physical_ranges(scenario, frame.columns))
    kept_rows = None if keep is None else np.flatnonzero(frame.select(keep).to_series().to_numpy())
    kept = frame if kept_rows is None else frame[kept_rows]
    if kept.height == 0:
        raise DataValidationError([Problem(source, "no usable trajectory row")])
    if "carCenterXft" not in derived:  # feet from pixels at the scenario's k: nothing to fit
        fit_pixel_scale(kept, report, warnings, source)
    fit_sample = latlon_sample(frame, keep, warnings, source)

    cols, rows = drop_duplicates(*_sorted_columns(kept, kept_rows), source, warnings, report)
    car_s, frame_s = cols["carId"], cols["frameNum"]
    same = check_order(car_s, frame_s, rows, source, warnings, report)
    starts = np.r_[0, np.flatnonzero(~same) + 1]
    site = {c: np.multiply(cols[c], k, out=cols[c]) for c, k in SITE_SCALE.items()}
    corners = {f"c{i}{a}": site[f"boundingBox{i}{a.upper()}ft"] for i in range(1, 5) for a in "xy"}
    length, width = _per_track_medians(
        car_s, starts,
        _distance(corners["c1x"], corners["c1y"], corners["c2x"], corners["c2y"]),
        _distance(corners["c1x"], corners["c1y"], corners["c4x"], corners["c4y"]),
    )
    if "speed" in derived:
        site["speed"] = _speed_from_positions(site["carCenterXft"], site["carCenterYft"],
                                              frame_s / float(scenario.fps), same)
    frame_i, car_i = frame_s.astype(np.int32), car_s.astype(np.int64)  # ranges checked
    lane_file = cols["laneId"].astype(np.int32)
    heading = course_to_heading(cols["course"], inplace=True)
    piece = cut_at_gaps(frame_s, same, site["carCenterXft"], site["carCenterYft"], heading,
                        site["speed"], float(scenario.fps), rows, source, warnings, report)
    df = pd.DataFrame({
        "t": frame_s / float(scenario.fps),
        "frame": frame_i,
        "segment": np.zeros(len(frame_i), np.int16),
        "track_id": car_i + piece * PIECE_STRIDE if report.gaps_split else car_i,
        "car_id": car_i,
        "x": site["carCenterXft"],
        "y": site["carCenterYft"],
        "heading": heading,
        "speed": site["speed"],
        "length": length.astype(np.float32),
        "width": width.astype(np.float32),
        "lane_id": lane_file,
        **corners,
    }, copy=False)

    if polygons is not None and scenario.lanes_path is not None:
        lane_file = _check_lanes(polygons, cols["carCenterX"], cols["carCenterY"], lane_file,
                                 rows, scenario.lanes_path.name, report)
        df["lane_id"] = lane_file
    report.lanes_seen = _lanes_seen(lane_file)
    if fit_sample is not None:
        fit_wgs84(fit_sample, scenario, report, warnings, source)
    report.rows_kept = len(df)
    report.vehicles = len(starts)
    report.first_frame, report.last_frame = int(frame_i.min()), int(frame_i.max())
    if report.gaps_split:  # the further pieces' ids sort after every vehicle's first piece
        df = df.sort_values(["track_id", "frame"], kind="stable", ignore_index=True)
    return df, report


def derive_missing(frame: pl.DataFrame, scenario: Scenario) -> tuple[pl.DataFrame, list[str]]:
    """A file without feet or speed columns (the Hong Kong freeway files): feet = pixel × the
    scenario's k [ft/px], speed a placeholder 0 (computed from the centres once the rows are
    sorted), ``course`` [deg] from the tail → head direction when it is missing too. Returns the
    frame and the names of the columns derived."""
    k = scenario.georef.ft_per_px
    exprs = [(pl.col(px) * k).alias(ft) for ft, px in FT_FROM_PIXEL.items()
             if ft not in frame.columns]
    exprs += [pl.lit(0.0, pl.Float64).alias(c) for c in FROM_POSITIONS if c not in frame.columns]
    if "course" not in frame.columns and all(c in frame.columns for c in COURSE_FROM):
        hx, hy, tx, ty = (frame.get_column(c).to_numpy() for c in COURSE_FROM)
        course = np.degrees(np.arctan2(hy - ty, hx - tx)) % 360.0  # image: +X towards +Y
        exprs.append(pl.lit(pl.Series("course", course, pl.Float64)).alias("course"))
    if not exprs:
        return frame, []
    return frame.with_columns(exprs), [e.meta.output_name() for e in exprs]


def _speed_from_positions(x: np.ndarray, y: np.ndarray, t: np.ndarray, same: np.ndarray
                          ) -> np.ndarray:
    """Speed [m/s] of rows sorted by vehicle and time from their centres ``x, y`` [m] at ``t``
    [s]: central differences, one-sided at a vehicle's first and last row, 0 for a vehicle
    seen once. ``same[i]``: row i + 1 belongs to the vehicle of row i."""
    step = np.hypot(np.diff(x), np.diff(y)) / np.maximum(np.diff(t), 1e-9)
    step = np.where(same, step, np.nan)  # no step between two vehicles
    before, after = np.r_[np.nan, step], np.r_[step, np.nan]
    speed = np.where(np.isnan(before), after, np.where(np.isnan(after), before,
                                                       (before + after) / 2))
    return np.nan_to_num(speed, nan=0.0)


def _sorted_columns(kept: pl.DataFrame, kept_rows: np.ndarray | None
                    ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """The used columns of the kept rows (new, writable arrays) ordered by carId then frameNum,
    stable, and their 0-based file rows (``kept_rows``: the file rows of ``kept``; None: all).

    polars computes the int64 key; numpy sorts it and gathers each column (fewer CPU seconds
    than a polars sort of the chunked parse)."""
    key = pl.col("carId").cast(pl.Int64) * (1 << FRAME_BITS) + pl.col("frameNum").cast(pl.Int64)
    order = np.argsort(kept.select(key).to_series().to_numpy(), kind="stable")
    cols = {c: kept.get_column(c).to_numpy()[order] for c in USED_COLUMNS}
    return cols, order if kept_rows is None else kept_rows[order]


def _distance(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
    """Point-to-point distance sqrt(dx² + dy²) [same unit], with two temporaries at most."""
    dx = np.subtract(ax, bx)
    dy = np.subtract(ay, by)
    np.multiply(dx, dx, out=dx)
    np.multiply(dy, dy, out=dy)
    return np.sqrt(np.add(dx, dy, out=dx), out=dx)


def _per_track_medians(car: np.ndarray, starts: np.ndarray, *values: np.ndarray
                       ) -> list[np.ndarray]:
    """Median of each of ``values`` over each vehicle's run of rows, broadcast back per row.

    The median of an even count is the mean of the two middle values, (a + b) / 2, as pandas'.
    """
    names = [f"v{i}" for i in range(len(values))]
    runs = pl.DataFrame({"car": car, **dict(zip(names, values, strict=True))})
    middle = [
        ((pl.col(n).quantile(0.5, "lower") + pl.col(n).quantile(0.5, "higher")) / 2).alias(n)
        for n in names
    ]
    med = runs.group_by("car", maintain_order=True).agg(middle)
    counts = np.diff(np.r_[starts, len(car)])
    return [np.repeat(med.get_column(n).to_numpy(), counts) for n in names]


def _check_lanes(polygons: list[np.ndarray], x_px: np.ndarray, y_px: np.ndarray,
                 lane_file: np.ndarray, rows: np.ndarray, lanes_name: str,
                 report: FileReport) -> np.ndarray:
    """Compare the file's laneId with the official polygon test; warn about disagreements.

    Returns the laneIds to keep: the file's, or the polygon test's when fewer than
    :data:`MIN_LANE_AGREEMENT` of the rows agree and the file has laneIds at all (all −1: a
    file without labels, kept as it is)."""
    source = report.path
    expected = lane_id_at(polygons, x_px, y_px)
    agree = expected == lane_file
    report.lane_agreement = float(agree.mean())
    if agree.all():
        return lane_file
    bad = np.flatnonzero(~agree)
    relabel = report.lane_agreement < MIN_LANE_AGREEMENT and bool((lane_file >= 0).any())
    report.warnings.append(Problem(
        source, f"laneId differs from the official polygon test ({len(polygons)} polygons of "
        f"{lanes_name}) in {len(bad)} of {len(agree)} rows ({report.lane_agreement:.1%} agree)"
        + ("; labelled with other polygons: the polygon test's laneIds are used" if relabel
           else ""),
        None, "laneId"))
    report.warnings.extend(
        Problem(source, f"laneId {lane_file[i]} but the polygon test gives {expected[i]}",
                int(rows[i]) + 1, "laneId")
        for i in bad[:LANE_EXAMPLES]
    )
    return expected.astype(lane_file.dtype, copy=False) if relabel else lane_file


def _lanes_seen(lane_id: np.ndarray) -> list[int]:
    """Sorted distinct laneIds ≥ 0 (a bincount: laneIds are small integers)."""
    valid = lane_id[lane_id >= 0]
    if len(valid) == 0:
        return []
    if valid.max() > 1_000_000:
        return sorted(int(v) for v in np.unique(valid))
    return np.flatnonzero(np.bincount(valid)).tolist()
