"""The bad-input policy on parsed values: what is an error, what a warning (rows 1-based).

Values (:func:`check_values`): non-integral ids and out-of-range frameNum/carId are errors;
rows with a missing (non-finite) used value, and rows with a value outside its physical range
(:mod:`.ranges`, when the table is given), are dropped with a warning. Order
(:func:`check_order`, on rows sorted by vehicle and frame, duplicates dropped by
:mod:`.duplicates`): frames going backwards within a vehicle in file order (the rows are sorted)
and gaps in a vehicle's frames are warnings (:mod:`.gaps` decides which gaps cut the track).
The checks run as polars expressions, one pass over the columns; numpy only locates the rows
once a check has failed.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import polars as pl

from citysim_twin.errors import DataValidationError, Problem
from citysim_twin.io.citysim.columns import INTEGER_COLUMNS, INTEGER_RANGES, RANGE_CHECKED, USED_COLUMNS
from citysim_twin.io.citysim.ranges import PhysicalRange
from citysim_twin.io.citysim.report import MAX_LISTED, FileReport, row_problems

GAP_EXAMPLES = 5
"""Gaps listed with their row after the summary line."""


def _flag_expressions() -> list[pl.Expr]:
    """One boolean per check: True when some row fails it."""
    exprs = []
    for col in INTEGER_COLUMNS:
        c = pl.col(col)
        exprs.append((c.is_finite() & (c != c.round())).any().alias(f"integer:{col}"))
    for col in RANGE_CHECKED:
        c = pl.col(col)
        low, high = INTEGER_RANGES[col]
        exprs.append((c.is_finite() & ((c < low) | (c > high))).any().alias(f"range:{col}"))
    exprs += [(~pl.col(col).is_finite()).any().alias(f"missing:{col}") for col in USED_COLUMNS]
    return exprs


def check_values(frame: pl.DataFrame, source: str, warnings: list[Problem],
                 ranges: Sequence[PhysicalRange] = ()) -> pl.Expr | None:
    """Check the used columns of a parsed file (and the physical ``ranges``); errors are
    raised, warnings appended.

    Returns the filter of the rows kept (None: every row is kept).
    """
    if frame.height == 0:
        return None
    extremes = [e for i, r in enumerate(ranges) for e in r.extremes(i)]
    flags = frame.select(_flag_expressions() + extremes).row(0, named=True)
    out_of_range = _failed_ranges(frame, source, warnings, ranges, flags)
    errors: list[Problem] = []
    for col in INTEGER_COLUMNS:
        if flags[f"integer:{col}"]:
            a = frame.get_column(col).to_numpy()
            bad = np.flatnonzero(np.isfinite(a) & (a != np.round(a)))
            errors += row_problems(source, bad + 1, col, f"not an integer (e.g. {a[bad[0]]!r})")
    for col in RANGE_CHECKED:
        if flags[f"range:{col}"]:
            a = frame.get_column(col).to_numpy()
            low, high = INTEGER_RANGES[col]
            bad = np.flatnonzero(np.isfinite(a) & ((a < low) | (a > high)))
            errors += row_problems(source, bad + 1, col,
                                   f"{a[bad[0]]:g} is outside the valid range {low:.0f}..{high:.0f}")
    missing = [col for col in USED_COLUMNS if flags[f"missing:{col}"]]
    for col in missing:
        nan = ~np.isfinite(frame.get_column(col).to_numpy())
        warnings.extend(row_problems(source, np.flatnonzero(nan) + 1, col,
                                     "missing value; row dropped"))
    if errors:
        raise DataValidationError(errors)
    if not missing and not out_of_range:
        return None
    return pl.all_horizontal([pl.col(col).is_finite() for col in missing]
                             + [~r.outside() for r in out_of_range])


def check_ranges(frame: pl.DataFrame, source: str, warnings: list[Problem],
                 ranges: Sequence[PhysicalRange]) -> pl.Expr | None:
    """Only the physical ``ranges`` of :func:`check_values`: warnings appended, the filter of the
    rows kept returned (None: every row is kept)."""
    if frame.height == 0 or not ranges:
        return None
    flags = frame.select([e for i, r in enumerate(ranges) for e in r.extremes(i)]).row(0, named=True)
    failed = _failed_ranges(frame, source, warnings, ranges, flags)
    return pl.all_horizontal([~r.outside() for r in failed]) if failed else None


def _failed_ranges(frame: pl.DataFrame, source: str, warnings: list[Problem],
                   ranges: Sequence[PhysicalRange], flags: dict) -> list[PhysicalRange]:
    """The ranges some row is outside of (by their extremes in ``flags``, then row by row),
    with their warnings appended."""
    failed = []
    for i, r in enumerate(ranges):
        if not r.passed_by(flags[f"min:{i}"], flags[f"max:{i}"]):
            problems = _range_problems(frame, source, r)  # none when only ±inf (missing) failed
            if problems:
                failed.append(r)
                warnings.extend(problems)
    return failed


def _range_problems(frame: pl.DataFrame, source: str, check: PhysicalRange) -> list[Problem]:
    """One warning per row outside ``check`` (with its value) up to MAX_LISTED, then a summary."""
    out = frame.select(pl.col(check.column).alias("w"), check.value.alias("v"),
                       check.outside().alias("out"))
    rows = np.flatnonzero(out.get_column("out").to_numpy())
    shown = rows[:MAX_LISTED]
    written, values = (out.get_column(c).to_numpy()[shown] for c in ("w", "v"))
    problems = [Problem(source, check.describe(float(w), float(v)), int(r) + 1, check.column)
                for r, w, v in zip(shown, written, values, strict=True)]
    if len(rows) > MAX_LISTED:
        problems.append(Problem(source, f"{len(rows) - MAX_LISTED} more row(s) outside the "
                                "physical range; rows dropped", None, check.column))
    return problems


def check_order(car: np.ndarray, frame: np.ndarray, rows: np.ndarray, source: str,
                warnings: list[Problem], report: FileReport) -> np.ndarray:
    """Backwards frames and gaps of rows sorted by (carId, frameNum), without duplicate keys
    (:mod:`.duplicates` has dropped them).

    ``car``, ``frame``: the sorted ids (float64); ``rows``: their 0-based file rows. Appends
    warnings; sets ``report.gaps``. Returns ``same``: whether each row (from the second)
    belongs to the same vehicle as the previous one.
    """
    same = car[1:] == car[:-1]
    dframe = np.diff(frame)
    if np.any(same & (rows[1:] < rows[:-1])):  # rare: file order is not frame order
        warnings.extend(row_problems(
            source, _backwards_rows(car, frame, rows) + 1, "frameNum",
            "frame goes backwards for this vehicle (file order); rows sorted"))
    gap_at = np.flatnonzero(same & (dframe > 1)) + 1
    report.gaps = len(gap_at)
    if len(gap_at):
        missing = int((dframe[gap_at - 1] - 1).sum())
        warnings.append(Problem(
            source, f"{len(gap_at)} gap(s) in vehicles' frames ({missing} missing frames in "
            f"{len(np.unique(car[gap_at]))} vehicles); rows kept, nothing filled in", None, "frameNum"))
        first = gap_at[np.argsort(rows[gap_at], kind="stable")[:GAP_EXAMPLES]]
        warnings.extend(
            Problem(source, f"carId {int(car[i])} jumps from frame {int(frame[i - 1])} to "
                    f"{int(frame[i])}", int(rows[i]) + 1, "frameNum")
            for i in first
        )
    return same


def _backwards_rows(car: np.ndarray, frame: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Sorted 0-based file rows whose frame is lower than the previous row of the same vehicle
    in file order (inputs: the sorted table's ids and file rows)."""
    in_file = np.argsort(rows, kind="stable")
    car_f, frame_f, rows_f = car[in_file], frame[in_file], rows[in_file]
    by_car = np.argsort(car_f, kind="stable")
    car_c, frame_c = car_f[by_car], frame_f[by_car]
    back = np.flatnonzero((car_c[1:] == car_c[:-1]) & (np.diff(frame_c) < 0)) + 1
    return np.sort(rows_f[by_car][back])
