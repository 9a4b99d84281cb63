"""The reader's entry points: one file (:func:`read_file`) or a file/folder (:func:`read_tracks`).

A file is parsed (:mod:`.parse`), checked and converted (:mod:`.convert`) — or, when it is a
canonical track table already, only conformed — and cached as Parquet (:mod:`citysim_twin.io.cache`),
keyed on the file's fingerprint, the site settings and the lane file. A folder's segments are
read in file-name order; every error of every file is collected, then raised once.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pandas as pd
import polars as pl
import pyarrow as pa

from citysim_twin import tracks as tr
from citysim_twin.console import progress
from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.io import cache
from citysim_twin.io.citysim.columns import is_canonical_parquet
from citysim_twin.io.citysim.convert import convert
from citysim_twin.io.citysim.discovery import find_recording, is_synthetic
from citysim_twin.io.citysim.fits import combined_georef
from citysim_twin.io.citysim.parse import read_raw
from citysim_twin.io.citysim.ranges import canonical_ranges
from citysim_twin.io.citysim.report import FileReport, ReadReport
from citysim_twin.io.citysim.validate import check_ranges
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

READER_RULES = 3
"""Part of the cache key: bumped when this reader's output for the same file changes (2:
duplicates dropped by :mod:`.duplicates`, tracks cut at gaps by :mod:`.gaps`; 3: a canonical
Parquet's own segments kept)."""


def _lane_polygons(scenario: Scenario) -> tuple[list[np.ndarray] | None, str | None]:
    """The scenario's lane polygons, checked against its frame and ``[lanes] count``, and the
    lane file's fingerprint (None, None without a lane file)."""
    if scenario.lanes_path is None:
        return None, None
    return site_lane_polygons(scenario), cache.file_fingerprint(scenario.lanes_path)


def _read_canonical_parquet(path: Path, source: str, scenario: Scenario
                            ) -> tuple[pd.DataFrame, FileReport]:
    """A canonical track table, rows outside :func:`~.ranges.canonical_ranges` dropped (with a
    warning naming the file row)."""
    warnings: list[Problem] = []
    try:
        df = pd.read_parquet(path)
        frame = pl.from_pandas(df[[c for c in df.columns if df[c].dtype.kind == "f"]])
        keep = check_ranges(frame, source, warnings, canonical_ranges(scenario, frame.columns))
        if keep is not None:
            df = df[frame.select(keep).to_series().to_numpy()]
        df = tr.conform(df)
    except (ValueError, OSError, pa.ArrowException) as exc:
        raise UserInputError(f"{source}: not a canonical track table: {exc}") from None
    # the table's own segments are kept (a replay of a folder holds several: read as segment 0
    # their vehicles of one car_id would merge); a vehicle cut at a gap stays cut
    df["track_id"] = tr.make_track_id(df["segment"].to_numpy(), df["car_id"].to_numpy(),
                                      tr.piece_of(df["track_id"].to_numpy()))
    rep = FileReport(path=source, segment=0, rows=len(df), rows_kept=len(df),
                     vehicles=int(df["car_id"].nunique()),
                     first_frame=int(df["frame"].min()) if len(df) else None,
                     last_frame=int(df["frame"].max()) if len(df) else None,
                     lanes_seen=sorted(int(v) for v in df["lane_id"].unique() if v >= 0),
                     warnings=warnings)
    return df, rep


def _with_segment(df: pd.DataFrame, segment: int) -> pd.DataFrame:
    """``df`` (read as segment 0) as segment ``segment``: its block of track ids added (a
    table of several segments of its own keeps them)."""
    if segment and df["segment"].nunique() <= 1:
        df["segment"] = np.int16(segment)
        df["track_id"] = tr.make_track_id(segment, df["car_id"].to_numpy(),
                                          tr.piece_of(df["track_id"].to_numpy()))
    return df


def read_file(path: str | Path, scenario: Scenario, *, segment: int = 0, use_cache: bool = True
              ) -> tuple[pd.DataFrame, FileReport]:
    """One trajectory file → (canonical table, FileReport). Raises on errors, never on warnings."""
    path = Path(path)
    source = display_path(path)
    if not path.is_file():
        raise UserInputError(f"{source}: trajectory file not found")
    polygons, lanes_fp = _lane_polygons(scenario)
    key = None
    if use_cache:
        key = cache.cache_key(
            kind="citysim-file", rules=READER_RULES, file=cache.file_fingerprint(path),
            site=scenario.name,
            fps=scenario.fps,
            lanes=lanes_fp, georef=scenario.georef.describe(),
        )
        hit = cache.load(key)
        if hit is not None:
            df, meta = hit
            return _with_segment(df, segment), FileReport.from_meta(meta["report"], source, segment)
    if is_canonical_parquet(path):
        df, rep = _read_canonical_parquet(path, source, scenario)
    else:
        frame, header_warnings = read_raw(path, source)
        df, rep = convert(frame, source, scenario, polygons)
        rep.warnings[:0] = header_warnings
    df = tr.conform(df, sort=False)
    df.attrs.update(site=scenario.name, source=source, fps=float(scenario.fps), frame="site")
    if key is not None:
        cache.store(key, df, {"report": rep.to_meta()})
    rep.segment = segment
    return _with_segment(df, segment), rep


def read_tracks(source: str | Path, scenario: Scenario, *, strict: bool = False,
                use_cache: bool = True) -> tuple[pd.DataFrame, ReadReport]:
    """Canonical tracks of a CitySim file or folder → ``(tracks, ReadReport)``.

    ``source``: a ``.csv``/``.csv.gz``/``.parquet`` trajectory file or a CitySim folder (see
    :func:`find_recording`); segments are numbered in file-name order. ``strict`` turns warnings
    into errors. Raises :class:`~citysim_twin.errors.DataValidationError` listing every problem of
    every file.
    """
    source = Path(source)
    if source.is_dir():
        recording = find_recording(source, scenario)
        files, synthetic = list(recording.trajectory_files), recording.synthetic
    elif source.is_file():
        files = [source]
        synthetic = is_synthetic(source.parent, source.parent.parent)
    else:
        raise UserInputError(f"{display_path(source)}: no such file or folder")
    tables, reports, errors = [], [], []
    for segment, path in progress(list(enumerate(files)), "reading trajectories"):
        try:
            df, rep = read_file(path, scenario, segment=segment, use_cache=use_cache)
        except DataValidationError as exc:
            errors.extend(exc.problems)
            continue
        tables.append(df)
        reports.append(rep)
    if strict:
        errors.extend(p for r in reports for p in r.warnings)
    if errors:
        raise DataValidationError(errors)
    df = tables[0] if len(tables) == 1 else pd.concat(tables, ignore_index=True)
    georef, ft_per_px, georef_source = combined_georef(scenario, reports)
    df.attrs.update(site=scenario.name, source=display_path(source), synthetic=bool(synthetic),
                    fps=float(scenario.fps), frame="site")
    report = ReadReport(display_path(source), scenario.name, reports, georef, ft_per_px,
                        synthetic, georef_source)
    problems = report.problems
    if problems:
        log.warning("%s: %d data warning(s), first: %s", display_path(source),
                    len(problems), problems[0])
    for p in problems:
        log.debug("%s", p)
    return df, report
