"""CitySim trajectory files → canonical tracks, with validation and a cache.

Reads one ``.csv`` / ``.csv.gz`` / ``.parquet`` file or a CitySim folder
(``Trajectories/<Name>-NN.csv`` …, see :func:`find_recording`). The parts, one job each:

* :mod:`.discovery` — which files of a folder are trajectory segments and signal logs;
* :mod:`.columns` — the columns used and the header check (aliases, duplicates, missing);
* :mod:`.parse` — polars lazy scan of the used columns; pyarrow names bad rows and cells;
* :mod:`.validate` — the bad-input policy on values and on the order of rows;
* :mod:`.duplicates` — repeated (carId, frameNum) rows: exact ones and conflicting ones dropped
  by a documented rule;
* :mod:`.gaps` — which gaps in a vehicle's frames a straight line bridges, where a track is cut;
* :mod:`.ranges` — the physical range of every float column (one table);
* :mod:`.convert` — units and frames (feet → site metres with y flipped, mph → m/s, ``course``
  → heading), per-track length/width medians, the laneId polygon check;
* :mod:`.fits` — pixel scale [ft/px] per file and the WGS84 similarity fit (when Lat/Lon);
* :mod:`.report` — :class:`FileReport` / :class:`ReadReport`;
* :mod:`.read` — the entry points and the Parquet cache.

Default policy for bad input (every problem is collected per file with file, row, column):

* **error** (raises :class:`~citysim_twin.errors.DataValidationError`): missing required columns,
  duplicate column names, non-numeric or non-integral values, rows with the wrong number of
  fields, out-of-range ids, no usable row at all;
* **warning** (rows kept or dropped as said, listed in ``report.problems``): rows with missing
  values (dropped), rows with a value outside its physical range (:mod:`.ranges`; dropped),
  unknown or unused-but-missing columns (ignored), duplicate (carId, frameNum) rows (exact
  copies dropped, conflicting ones resolved by :mod:`.duplicates`), frames going backwards
  within a vehicle in file order (sorted), gaps in a vehicle's frames (bridged or the track cut,
  :mod:`.gaps`), laneId disagreeing with the official polygon test, unusable Lat/Lon;
* ``strict=True`` turns every warning into an error.

A compressed file is decompressed within the bounds of :mod:`citysim_twin.io.compressed`
(a decompression bomb, a truncated stream or a bad CRC is a ``UserInputError`` naming the
file); the lane polygons are checked against the scenario's frame and ``[lanes] count``
(:func:`citysim_twin.io.lanes.check_lane_polygons`) before anything is rasterised.

Rows are data rows counted from 1 after the header (blank lines are not counted). The inverse
(canonical tracks → CitySim CSV) is :mod:`citysim_twin.io.citysim_writer`.
"""

from __future__ import annotations

from citysim_twin.io.citysim.columns import (
    CORNER_FT_COLUMNS,
    FIT_LATLON_COLUMNS,
    INTEGER_COLUMNS,
    INTEGER_RANGES,
    SITE_SCALE,
    USED_COLUMNS,
    header_problems,
)
from citysim_twin.io.citysim.discovery import SKIP_NAMES, Recording, find_recording
from citysim_twin.io.citysim.fits import FIT_SAMPLE, SCALE_SAMPLE
from citysim_twin.io.citysim.read import read_file, read_tracks
from citysim_twin.io.citysim.report import (
    GEOREF_ESTIMATE,
    GEOREF_FITTED,
    MAX_LISTED,
    FileReport,
    ReadReport,
)

__all__ = [
    "CORNER_FT_COLUMNS",
    "FIT_LATLON_COLUMNS",
    "FIT_SAMPLE",
    "GEOREF_ESTIMATE",
    "GEOREF_FITTED",
    "INTEGER_COLUMNS",
    "INTEGER_RANGES",
    "MAX_LISTED",
    "SCALE_SAMPLE",
    "SITE_SCALE",
    "SKIP_NAMES",
    "USED_COLUMNS",
    "FileReport",
    "ReadReport",
    "Recording",
    "find_recording",
    "header_problems",
    "read_file",
    "read_tracks",
]
