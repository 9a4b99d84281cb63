"""CitySim trajectory files → canonical tracks (and back), with validation and a cache.

Reads one ``.csv`` / ``.csv.gz`` / ``.parquet`` file or a CitySim folder
(``Trajectories/<Name>-NN.csv`` …, see :func:`find_recording`). Columns are selected by name
(aliases ``carID``, ``frameNUM``, ``laneNumber`` accepted); Lat/Lon columns are optional.
All unit and frame conversions go through :mod:`citysim_twin.units` and :mod:`citysim_twin.geo`:
feet → site metres with y flipped, ``course`` → heading, mph → m/s; length and width are per-track
medians of the box corners. The pixel scale (ft/px) is fitted per file and, when Lat/Lon are
present, the WGS84 similarity transform too; both residuals go into the :class:`ReadReport`.

Default policy for bad input (every problem is collected per file with file, row, column):

* **error** (raises :class:`~citysim_twin.errors.DataValidationError`): missing required columns,
  duplicate column names, non-numeric or non-integral values, rows with the wrong number of
  fields, duplicate (carId, frameNum) rows, no usable row at all;
* **warning** (rows kept or dropped as said, listed in ``report.problems``): rows with missing
  values (dropped), unknown or unused-but-missing columns (ignored), frames going backwards
  within a vehicle in file order (sorted), gaps in a vehicle's frames, laneId disagreeing with the
  official polygon test, unusable Lat/Lon;
* ``strict=True`` turns every warning into an error.

Rows are data rows counted from 1 after the header (blank lines are not counted).
Only the columns the conversion uses are parsed and type-checked (see :data:`USED_COLUMNS`).
Reading is column-typed and multi-threaded (pyarrow.csv); a second read of an unchanged file
comes from the Parquet cache (:mod:`citysim_twin.io.cache`). The inverse (canonical tracks →
CitySim CSV) is :mod:`citysim_twin.io.citysim_writer`.
"""

from __future__ import annotations

import base64
import csv
import fnmatch
import gzip
import logging
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq

from citysim_twin import tracks as tr
from citysim_twin.console import progress
from citysim_twin.errors import (
    DataValidationError,
    Problem,
    UserInputError,
    display_path,
)
from citysim_twin.geo import (
    FT_TO_SITE,
    Georeference,
    GeorefFit,
    course_to_heading,
    fit_ft_per_px,
)
from citysim_twin.io import cache, fastcsv
from citysim_twin.io.lanes import lane_id_at, lane_polygons_cached
from citysim_twin.io.schema import ALIASES, CITYSIM_COLUMNS, LATLON_COLUMNS
from citysim_twin.units import FT_TO_M, MPH_TO_MS

log = logging.getLogger(__name__)

CORNER_FT_COLUMNS: tuple[str, ...] = tuple(f"boundingBox{i}{a}ft" for i in range(1, 5) for a in "XY")
INTEGER_COLUMNS: tuple[str, ...] = ("frameNum", "carId", "laneId")
INTEGER_RANGES: dict[str, tuple[float, float]] = {
    "frameNum": (0, 2**31 - 1), "carId": (0, tr.TRACK_ID_STRIDE - 1), "laneId": (-np.inf, np.inf),
}
GATHER_SCALE: dict[str, float] = {
    **{c: FT_TO_SITE[0] for c in ("carCenterXft", *CORNER_FT_COLUMNS) if c.endswith("Xft")},
    **{c: FT_TO_SITE[1] for c in ("carCenterYft", *CORNER_FT_COLUMNS) if c.endswith("Yft")},
    "speed": MPH_TO_MS,
}
"""Factors applied while the used columns are gathered: feet → site metres, mph → m/s."""
USED_COLUMNS: tuple[str, ...] = (
    "frameNum", "carId", "carCenterX", "carCenterY", "carCenterXft", "carCenterYft",
    *CORNER_FT_COLUMNS, "speed", "course", "laneId",
)
"""Required columns: parsed, type-checked and converted."""
FIT_LATLON_COLUMNS: tuple[str, ...] = ("carCenterLat", "carCenterLon")
SKIP_NAMES: tuple[str, ...] = ("._*", "*_located.csv", "metadata.csv")
"""Files in a trajectory folder that are never trajectories."""
MAX_LISTED = 20
"""Problems of one kind listed per file before a summary line."""
FIT_SAMPLE = 20_000
"""Points (evenly strided) used for the WGS84 fit of one file."""
SCALE_SAMPLE = 100_000
"""Rows (evenly strided) used for the pixel-scale fit of one file."""
_NUMERIC_TYPES = "iuf"


# ---------------------------------------------------------------------------------------------
# reports
@dataclass
class FileReport:
    """What was read from one trajectory file."""

    path: str
    segment: int
    rows: int = 0
    rows_kept: int = 0
    vehicles: int = 0
    first_frame: int | None = None
    last_frame: int | None = None
    ft_per_px: float | None = None
    scale_fit: GeorefFit | None = None
    wgs84_fit: GeorefFit | None = None
    lane_agreement: float | None = None  # fraction of rows whose laneId = polygon test
    lanes_seen: list[int] = field(default_factory=list)
    gaps: int = 0
    warnings: list[Problem] = field(default_factory=list)
    cached: bool = False
    fit_sample: np.ndarray | None = field(default=None, repr=False)  # (n, 4) x, y, lon, lat

    def describe(self) -> dict:
        out = {
            k: v for k, v in asdict(self).items()
            if k not in ("fit_sample", "warnings", "scale_fit", "wgs84_fit")
        }
        out["warnings"] = [str(p) for p in self.warnings]
        for name in ("scale_fit", "wgs84_fit"):
            fit = getattr(self, name)
            out[name] = None if fit is None else asdict(fit)
        return out

    def to_meta(self) -> dict:
        out = self.describe()
        out["warnings"] = [asdict(p) for p in self.warnings]
        if self.fit_sample is not None:  # base64 of float64: JSON lists parse 10x slower
            sample = np.ascontiguousarray(self.fit_sample, "<f8")
            out["fit_sample"] = base64.b64encode(sample.tobytes()).decode("ascii")
        else:
            out["fit_sample"] = None
        return out

    @classmethod
    def from_meta(cls, meta: dict, path: str, segment: int) -> FileReport:
        meta = dict(meta)
        meta["warnings"] = [Problem(**p) for p in meta.get("warnings", [])]
        for name in ("scale_fit", "wgs84_fit"):
            if meta.get(name) is not None:
                meta[name] = GeorefFit(**meta[name])
        if meta.get("fit_sample") is not None:
            raw = base64.b64decode(meta["fit_sample"])
            meta["fit_sample"] = np.frombuffer(raw, "<f8").reshape(-1, 4).copy()
        meta.update(path=path, segment=segment, cached=True)
        return cls(**{k: v for k, v in meta.items() if k in cls.__dataclass_fields__})


@dataclass
class ReadReport:
    """Summary of a read: files, warnings (``problems``), fitted scale and georeference."""

    source: str
    site: str
    files: list[FileReport]
    georef: Georeference
    ft_per_px: float | None
    synthetic: bool = False

    @property
    def problems(self) -> list[Problem]:
        """All warnings of all files (errors are raised, never reported here)."""
        return [p for f in self.files for p in f.warnings]

    def describe(self) -> dict:
        """JSON-friendly summary."""
        return {
            "source": self.source,
            "site": self.site,
            "synthetic": self.synthetic,
            "ft_per_px": self.ft_per_px,
            "px_per_m": None if not self.ft_per_px else 1.0 / (self.ft_per_px * FT_TO_M),
            "georeference": self.georef.describe(),
            "files": [f.describe() for f in self.files],
            "problems": [str(p) for p in self.problems],
        }


# ---------------------------------------------------------------------------------------------
# finding files
@dataclass(frozen=True)
class Recording:
    """Files of one CitySim recording folder."""

    root: Path
    trajectory_files: tuple[Path, ...]
    signal_files: tuple[Path, ...]
    synthetic: bool

    def signal_for(self, trajectory_file: str | Path) -> Path | None:
        """The signal file of a trajectory segment (``<Name>-NN`` prefix), or the only one."""
        stem = _stem(Path(trajectory_file))
        matches = [s for s in self.signal_files if s.name.startswith(stem)]
        if len(matches) == 1:
            return matches[0]
        return self.signal_files[0] if len(self.signal_files) == 1 else None


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".csv.gz", ".csv", ".parquet"):
        if name.endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _skipped(name: str) -> bool:
    return any(fnmatch.fnmatch(name, pat) for pat in SKIP_NAMES)


def _matching(folder: Path, patterns, *, recursive: bool = False) -> list[Path]:
    if not folder.is_dir():
        return []
    files = folder.rglob("*") if recursive else folder.iterdir()
    return sorted(
        p for p in files
        if p.is_file() and not _skipped(p.name) and any(fnmatch.fnmatch(p.name, pat) for pat in patterns)
    )


def find_recording(root: str | Path, scenario) -> Recording:
    """Trajectory and signal files of a CitySim folder (``root``, ``root/<folder name>`` or the
    folder of trajectories itself), matched by the scenario's file patterns.

    Raises :class:`UserInputError` when no trajectory file is found.
    """
    root = Path(root)
    if not root.is_dir():
        raise UserInputError(f"{display_path(root)}: not a folder")
    if root.name == "Trajectories":  # given the trajectory folder itself: the site is its parent
        root = root.parent
    candidates = [root] + [root / name for name in scenario.folder_names]
    for site_dir in candidates:
        for traj_dir in (site_dir / "Trajectories", site_dir):
            files = _matching(traj_dir, scenario.trajectory_patterns)
            files = [f for f in files if not _is_signal(f, scenario)]
            if files:
                signals = [
                    s for s in _matching(site_dir, scenario.signal_patterns, recursive=True)
                    if s not in files
                ] if scenario.signal_patterns else []
                synthetic = any((d / "SYNTHETIC.md").is_file() for d in (site_dir, traj_dir))
                return Recording(site_dir, tuple(_dedupe_segments(files)), tuple(signals), synthetic)
    patterns = ", ".join(scenario.trajectory_patterns)
    raise UserInputError(
        f"{display_path(root)}: no trajectory files ({patterns}) in it, in its Trajectories/ "
        f"folder or in a site folder named {', '.join(scenario.folder_names)}"
    )


def _is_signal(path: Path, scenario) -> bool:
    return any(fnmatch.fnmatch(path.name, pat) for pat in scenario.signal_patterns)


def _dedupe_segments(files: list[Path]) -> list[Path]:
    """One file per segment: prefer .parquet, then .csv, then .csv.gz of the same stem."""
    rank = {".parquet": 0, ".csv": 1, ".gz": 2}
    best: dict[str, Path] = {}
    for f in files:
        stem = _stem(f)
        if stem not in best or rank.get(f.suffix, 3) < rank.get(best[stem].suffix, 3):
            best[stem] = f
    return sorted(best.values())


# ---------------------------------------------------------------------------------------------
# raw columns
def _row_problems(source, rows, column, message, limit=MAX_LISTED) -> list[Problem]:
    """One problem per row (1-based) up to ``limit``, then one summary."""
    rows = np.asarray(rows)
    out = [Problem(source, message, int(r), column) for r in rows[:limit]]
    if len(rows) > limit:
        out.append(Problem(source, f"{message}: {len(rows) - limit} more row(s) like this",
                           None, column))
    return out


def _header_columns(path: Path) -> list[str]:
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rt", encoding="utf-8-sig", newline="") as fh:
            line = fh.readline()
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise UserInputError(f"{display_path(path)}: cannot read: {exc}") from None
    return next(csv.reader([line.rstrip("\r\n")]), [])


def _map_columns(source: str, names: list[str]) -> tuple[dict[str, str], list[Problem], list[Problem]]:
    """Official name → file name, plus (errors, warnings) about the header."""
    errors: list[Problem] = []
    warnings: list[Problem] = []
    mapping: dict[str, str] = {}
    known = set(CITYSIM_COLUMNS)
    for name in names:  # file spelling kept: it is what pyarrow selects by
        official = ALIASES.get(name.strip(), name.strip())
        if official in mapping:
            errors.append(Problem(source, f"duplicate column (also given as '{mapping[official]}')",
                                  column=name))
        elif official in known:
            mapping[official] = name
        elif name.strip():
            warnings.append(Problem(source, "unknown column, ignored", column=name))
    for col in USED_COLUMNS:
        if col not in mapping:
            errors.append(Problem(source, "missing required column", column=col))
    unused_missing = [c for c in CITYSIM_COLUMNS
                      if c not in mapping and c not in USED_COLUMNS and c not in LATLON_COLUMNS]
    if unused_missing and not errors:
        warnings.append(Problem(source, "column(s) of the CitySim schema missing (not used): "
                                + ", ".join(unused_missing)))
    return mapping, errors, warnings


def _columns_from_table(table: pa.Table, mapping: dict[str, str], source: str):
    """Official name → float64 numpy array; errors for non-numeric columns."""
    arrays: dict[str, np.ndarray] = {}
    errors: list[Problem] = []
    for official, name in mapping.items():
        col = table.column(name)
        if pa.types.is_integer(col.type) or pa.types.is_floating(col.type) or pa.types.is_null(col.type):
            arrays[official] = col.to_numpy().astype(np.float64, copy=False) if len(col) else np.zeros(0)
        elif pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            values = pd.to_numeric(pd.Series(col.to_numpy(zero_copy_only=False)), errors="coerce")
            raw = pd.Series(col.to_numpy(zero_copy_only=False)).astype("string").str.strip()
            blank = raw.isna() | raw.eq("") | raw.str.lower().isin(["nan", "null", "na"])
            bad = np.flatnonzero((values.isna() & ~blank).to_numpy())
            if len(bad):
                shown = raw.iloc[bad[0]]
                errors += _row_problems(source, bad + 1, name,
                                        f"not a number (e.g. {shown!r})")
            arrays[official] = values.to_numpy(np.float64)
        else:
            errors.append(Problem(source, f"column has type {col.type}, expected numbers", column=name))
    return arrays, errors


def _read_csv_columns_polars(path: Path, mapping: dict[str, str]):
    """Fast path: polars' multi-threaded CSV reader parses only the used columns as float64.

    Returns None when polars cannot parse the file cleanly or finds empty cells (a short, ragged
    row looks like one to polars); the pyarrow path then locates every bad row and cell."""
    import polars as pl

    names = list(mapping.values())
    try:
        frame = pl.read_csv(path, columns=names, schema_overrides={n: pl.Float64 for n in names},
                            null_values=["", "NaN", "nan", "NA", "null", "NULL"])
    except (pl.exceptions.PolarsError, OSError, ValueError):
        return None
    if frame.width != len(names) or any(frame.null_count().row(0)):
        return None
    return {official: frame.get_column(name).to_numpy().astype(np.float64, copy=False)
            for official, name in mapping.items()}


class _Checked(dict):
    """Columns already known finite, with valid integer columns (the native parser's)."""


def _read_csv_columns(path: Path, mapping: dict[str, str], source: str,
                      header: list[str] | None = None):
    """Parse the used columns of a CitySim CSV as float64: the native accelerator on plain
    files (:mod:`.fastcsv`), else polars, else pyarrow (which locates every bad cell)."""
    if header is not None and not path.name.endswith(".gz"):
        integers = {mapping[c]: INTEGER_RANGES[c] for c in INTEGER_COLUMNS if c in mapping}
        sampled = {mapping[c]: FIT_SAMPLE for c in FIT_LATLON_COLUMNS if c in mapping}
        native = fastcsv.read_columns(path, header, list(mapping.values()), integers, sampled)
        if native is not None:
            arrays = {official: native[name] for official, name in mapping.items()}
            return _Checked(arrays), []
    arrays = _read_csv_columns_polars(path, mapping)
    if arrays is not None:
        return arrays, []
    wanted = {name: pa.float64() for name in mapping.values()}
    read_opts = pacsv.ReadOptions(use_threads=True)  # 1 MiB blocks: least CPU (measured)
    conv = pacsv.ConvertOptions(column_types=wanted, include_columns=list(wanted),
                                strings_can_be_null=True)
    try:
        table = pacsv.read_csv(path, read_options=read_opts, convert_options=conv)
        return _columns_from_table(table, mapping, source)
    except pa.ArrowInvalid:
        pass  # locate every bad cell / row in the slow path below
    errors: list[Problem] = []

    def bad_row(row) -> str:
        where = f"row {row.number - 1}" if row.number is not None else "a row"
        errors.append(Problem(source, f"{where} has {row.actual_columns} field(s), expected "
                              f"{row.expected_columns}: {row.text[:60]!r}",
                              None if row.number is None else row.number - 1))
        return "skip"

    conv = pacsv.ConvertOptions(column_types={n: pa.string() for n in wanted},
                                include_columns=list(wanted), strings_can_be_null=True)
    try:
        table = pacsv.read_csv(
            path, read_options=pacsv.ReadOptions(use_threads=False),
            parse_options=pacsv.ParseOptions(invalid_row_handler=bad_row), convert_options=conv,
        )
    except pa.ArrowInvalid as exc:
        raise DataValidationError(errors + [Problem(source, f"not a readable CSV: {exc}")]) from None
    if errors:
        raise DataValidationError(errors)
    arrays, type_errors = _columns_from_table(table, mapping, source)
    return arrays, type_errors


def header_problems(path: str | Path) -> list[Problem]:
    """Errors in a trajectory file's header alone (missing, duplicate or unknown columns) — no
    site needed; ``[]`` when the header is usable or the file is a canonical track table."""
    path = Path(path)
    source = display_path(path)
    if path.suffix == ".parquet":
        if _is_canonical_parquet(path):
            return []
        try:
            names = pq.read_schema(path).names
        except (OSError, pa.ArrowException) as exc:
            return [Problem(source, f"cannot read Parquet: {exc}")]
    else:
        names = _header_columns(path)
    return _check_header(source, names)[1]


def _check_header(source: str, names: list[str]) -> tuple[dict[str, str], list[Problem], list[Problem]]:
    """:func:`_map_columns` of a header, with an empty header as its one error."""
    if not any(n.strip() for n in names):
        return {}, [Problem(source, "empty file: no header line")], []
    return _map_columns(source, names)


def _read_raw(path: Path, source: str):
    """Official name → float64 arrays of one file, and header warnings. Raises on errors."""
    if path.suffix == ".parquet":
        try:
            table = pq.read_table(path)
        except (OSError, pa.ArrowException) as exc:
            raise UserInputError(f"{source}: cannot read Parquet: {exc}") from None
        names = table.column_names
    else:
        table = None
        names = _header_columns(path)
    mapping, errors, warnings = _check_header(source, names)
    if errors:
        raise DataValidationError(errors)
    mapping = {k: v for k, v in mapping.items() if k in USED_COLUMNS or k in FIT_LATLON_COLUMNS}
    if table is not None:
        arrays, errors = _columns_from_table(table.select(list(mapping.values())), mapping, source)
    else:
        arrays, errors = _read_csv_columns(path, mapping, source, header=names)
    if errors:
        raise DataValidationError(errors)
    return arrays, warnings


# ---------------------------------------------------------------------------------------------
# conversion
def _is_canonical_parquet(path: Path) -> bool:
    if path.suffix != ".parquet":
        return False
    try:
        names = set(pq.read_schema(path).names)
    except (OSError, pa.ArrowException):
        return False
    return {"x", "y", "heading", "frame"} <= names


def _convert(arrays: dict[str, np.ndarray], source: str, scenario, polygons, fit_georef: bool):
    """Validated float columns of one file → (canonical table for segment 0, FileReport)."""
    n = len(arrays["frameNum"])
    report = FileReport(path=source, segment=0, rows=n)
    errors: list[Problem] = []
    warnings = report.warnings

    checked = isinstance(arrays, _Checked)
    # integral ids
    for col in () if checked else INTEGER_COLUMNS:
        a = arrays[col]
        if fastcsv.all_integers_within(a, -np.inf, np.inf):
            continue
        bad = np.flatnonzero(np.isfinite(a) & (a != np.round(a)))
        if len(bad):
            errors += _row_problems(source, bad + 1, col, f"not an integer (e.g. {a[bad[0]]!r})")
    for col in () if checked else ("frameNum", "carId"):
        a = arrays[col]
        low, high = INTEGER_RANGES[col]
        if fastcsv.all_integers_within(a, low, high):
            continue
        bad = np.flatnonzero(np.isfinite(a) & ((a < low) | (a > high)))
        if len(bad):
            errors += _row_problems(source, bad + 1, col,
                                    f"{a[bad[0]]:g} is outside the valid range {low:.0f}..{high:.0f}")
    # rows with missing values are dropped
    keep = None  # mask of kept rows, made only when a value is missing
    for col in () if checked else USED_COLUMNS:
        finite = fastcsv.all_finite(arrays[col])
        if finite or (finite is None and np.isfinite(arrays[col]).all()):
            continue
        nan = ~np.isfinite(arrays[col])
        warnings.extend(_row_problems(source, np.flatnonzero(nan) + 1, col,
                                      "missing value; row dropped"))
        keep = ~nan if keep is None else keep & ~nan
    if errors:
        raise DataValidationError(errors)
    all_kept = keep is None
    rows = None if all_kept else np.flatnonzero(keep)  # 0-based file rows of kept data
    if n == 0 or (rows is not None and len(rows) == 0):
        raise DataValidationError([Problem(source, "no usable trajectory row")])

    # scale fit (pixels vs feet of the centre) on every k-th kept row, in file order
    try:
        n_kept = n if all_kept else len(rows)
        every = slice(None, None, max(1, n_kept // SCALE_SAMPLE))
        pick = every if all_kept else rows[every]
        k, kfit = fit_ft_per_px(np.r_[arrays["carCenterX"][pick], arrays["carCenterY"][pick]],
                                np.r_[arrays["carCenterXft"][pick], arrays["carCenterYft"][pick]])
        report.ft_per_px, report.scale_fit = k, kfit
    except ValueError as exc:
        warnings.append(Problem(source, f"pixel scale not fitted: {exc}", column="carCenterX"))

    latlon = _latlon_sample(arrays, keep, n, warnings, source) if fit_georef else None

    # order: stable by car keeps file order within a vehicle (frame order, in CitySim files)
    car_f = arrays["carId"] if all_kept else arrays["carId"][rows]
    by_car = fastcsv.stable_order(car_f)
    if by_car is None:
        by_car = np.argsort(car_f, kind="stable")
    rows = by_car if all_kept else rows[by_car]
    # the used columns in this order and in site units (feet → metres with y flipped, mph →
    # m/s: one pass); their parsed arrays are recycled: ours, and 10⁶ rows of fresh memory cost
    take = _gather({col: arrays.pop(col) for col in USED_COLUMNS}, rows, reuse=all_kept,
                   scale=GATHER_SCALE)
    car_s, frame_s = take["carId"], take["frameNum"]
    same, dframe = car_s[1:] == car_s[:-1], np.diff(frame_s)
    if np.any(same & (dframe <= 0)):  # rare: frames out of order within a vehicle
        order = np.lexsort((frame_s, car_s))
        c_o, f_o = car_s[order], frame_s[order]
        dup = np.flatnonzero((c_o[1:] == c_o[:-1]) & (f_o[1:] == f_o[:-1])) + 1
        if len(dup):
            raise DataValidationError(_row_problems(
                source, np.sort(rows[order[dup]]) + 1, "frameNum",
                "duplicate (carId, frameNum): this vehicle already has a row at this frame"))
        back = np.flatnonzero(same & (dframe < 0)) + 1
        warnings.extend(_row_problems(
            source, np.sort(rows[back]) + 1, "frameNum",
            "frame goes backwards for this vehicle (file order); rows sorted"))
        take = {col: a[order] for col, a in take.items()}
        rows = rows[order]
        car_s, frame_s = take["carId"], take["frameNum"]
        same, dframe = car_s[1:] == car_s[:-1], np.diff(frame_s)
    frame, car = frame_s.astype(np.int32), car_s.astype(np.int64)  # frameNum ≤ 2³¹−1: checked

    # gaps
    gap_at = np.flatnonzero(same & (dframe > 1)) + 1
    report.gaps = len(gap_at)
    if len(gap_at):
        missing = int((dframe[gap_at - 1] - 1).sum())
        warnings.append(Problem(
            source, f"{len(gap_at)} gap(s) in vehicles' frames ({missing} missing frames in "
            f"{len(np.unique(car[gap_at]))} vehicles); rows kept", None, "frameNum"))
        first = gap_at[np.argsort(rows[gap_at], kind="stable")[:5]]
        warnings.extend(
            Problem(source, f"carId {car[i]} jumps from frame {frame[i - 1]} to {frame[i]}",
                    int(rows[i]) + 1, "frameNum")
            for i in first
        )

    # positions and box in the site frame [m] (converted by the gather)
    x, y = take["carCenterXft"], take["carCenterYft"]
    corners = {}
    for i in range(1, 5):
        corners[f"c{i}x"], corners[f"c{i}y"] = take[f"boundingBox{i}Xft"], take[f"boundingBox{i}Yft"]
    seg_len = _distance(corners["c1x"], corners["c1y"], corners["c2x"], corners["c2y"])
    seg_wid = _distance(corners["c1x"], corners["c1y"], corners["c4x"], corners["c4y"])
    starts = np.r_[0, np.flatnonzero(~same) + 1]
    length = _per_track_median(seg_len, starts, consume=True)
    width = _per_track_median(seg_wid, starts, consume=True)

    lane_file = take["laneId"].astype(np.int32)
    fps = float(scenario.fps)
    df = pd.DataFrame({
        "t": frame_s / fps,
        "frame": frame,
        "segment": np.zeros(len(frame), np.int16),
        "track_id": car,
        "car_id": car,
        "x": x,
        "y": y,
        "heading": _heading(take["course"]),
        "speed": take["speed"],  # m/s: converted by the gather
        "length": length.astype(np.float32),
        "width": width.astype(np.float32),
        "lane_id": lane_file,
        **corners,
    }, copy=False)

    # laneId against the official polygon test
    if polygons is not None:
        expected = lane_id_at(polygons, take["carCenterX"], take["carCenterY"])
        agree = expected == lane_file
        report.lane_agreement = float(agree.mean())
        if not agree.all():
            bad = np.flatnonzero(~agree)
            warnings.append(Problem(
                source, f"laneId differs from the official polygon test ({len(polygons)} "
                f"polygons of {scenario.lanes_path.name}) in {len(bad)} of {len(agree)} rows "
                f"({report.lane_agreement:.1%} agree)", None, "laneId"))
            warnings.extend(
                Problem(source, f"laneId {lane_file[i]} but the polygon test gives {expected[i]}",
                        int(rows[i]) + 1, "laneId")
                for i in bad[:5]
            )
    seen = fastcsv.distinct_small_integers(take["laneId"], 65535)
    report.lanes_seen = seen if seen is not None else _lanes_seen(lane_file)

    # WGS84 fit when the centre Lat/Lon are present and usable
    if latlon is not None:
        xs, ys, lon, lat = latlon
        report.fit_sample = np.c_[xs, ys, lon, lat]
        try:
            report.wgs84_fit = scenario.georef.fitted_to_wgs84(xs, ys, lon, lat).fit
        except ValueError as exc:
            warnings.append(Problem(source, f"georeference not fitted: {exc}",
                                    column="carCenterLat"))

    report.rows_kept = len(df)
    report.vehicles = len(starts)
    report.first_frame, report.last_frame = int(frame.min()), int(frame.max())
    return df, report


def _latlon_sample(arrays: dict[str, np.ndarray], keep: np.ndarray | None, n: int,
                   warnings: list[Problem], source: str):
    """Site x, y [m] and lon, lat [deg] of the kept, usable rows among file rows 0, s, 2s, …
    (``s = fastcsv.sample_stride(n, FIT_SAMPLE)``), for the WGS84 fit; None without Lat/Lon.

    The native parser keeps only those rows of the Lat/Lon columns; full columns are sampled
    here the same way, so both paths fit the same points.
    """
    if not all(c in arrays for c in FIT_LATLON_COLUMNS):
        return None
    every = fastcsv.sample_stride(n, FIT_SAMPLE)
    lat, lon = arrays["carCenterLat"], arrays["carCenterLon"]
    if len(lat) == n:
        lat, lon = lat[::every], lon[::every]
    rows = np.arange(0, n, every)
    ok = np.isfinite(lat) & np.isfinite(lon) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
    ok &= (lat != 0) | (lon != 0)
    if keep is not None:
        ok &= keep[rows]
    if ok.sum() < 2:
        warnings.append(Problem(source, "Lat/Lon present but unusable; approximate "
                                "georeference kept", column="carCenterLat"))
        return None
    rows = rows[ok]
    kx, ky = FT_TO_SITE  # the same products as the gathered site coordinates
    return (arrays["carCenterXft"][rows] * kx, arrays["carCenterYft"][rows] * ky,
            lon[ok], lat[ok])


def _lanes_seen(lane_id: np.ndarray) -> list[int]:
    """Sorted distinct laneIds ≥ 0 (a bincount: laneIds are small integers)."""
    valid = lane_id[lane_id >= 0]
    if len(valid) == 0:
        return []
    if valid.max() > 1_000_000:
        return sorted(int(v) for v in np.unique(valid))
    return np.flatnonzero(np.bincount(valid)).tolist()


def _heading(course: np.ndarray) -> np.ndarray:
    """Site heading [rad] from CitySim course [deg], overwriting ``course`` (ours)."""
    if fastcsv.course_to_heading_inplace(course):
        return course
    return course_to_heading(course, inplace=True)


def _distance(ax, ay, bx, by) -> np.ndarray:
    """Point-to-point distance sqrt(dx² + dy²) [same unit], with two temporaries at most."""
    native = fastcsv.distance(ax, ay, bx, by)
    if native is not None:
        return native
    dx = np.subtract(ax, bx)
    dy = np.subtract(ay, by)
    np.multiply(dx, dx, out=dx)
    np.multiply(dy, dy, out=dy)
    return np.sqrt(np.add(dx, dy, out=dx), out=dx)


def _gather(arrays: dict[str, np.ndarray], rows: np.ndarray, *, reuse: bool = False,
            scale: dict[str, float] | None = None) -> dict[str, np.ndarray]:
    """``{name: a[rows] · scale[name]}`` (factor 1 when not given), on all cores when the
    accelerator is available (``reuse``: the inputs' buffers may be recycled, see
    :func:`.fastcsv.gather`)."""
    names = list(arrays)
    factors = [float((scale or {}).get(n, 1.0)) for n in names]
    native = fastcsv.gather([arrays[n] for n in names], rows, reuse=reuse, scale=factors)
    if native is not None:
        return dict(zip(names, native))
    out = {n: arrays[n][rows] for n in names}
    for n, k in zip(names, factors, strict=True):
        if k != 1.0:
            np.multiply(out[n], k, out=out[n])
    return out


def _per_track_median(values: np.ndarray, starts: np.ndarray, *, consume: bool = False
                      ) -> np.ndarray:
    """Median of ``values`` over each run [starts[i], starts[i+1]), broadcast back per row
    (``consume``: ``values`` may be overwritten)."""
    if np.isfinite(values).all():
        native = fastcsv.run_median(values, starts, consume=consume)
        if native is not None:
            return native
    groups = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(values)]))
    med = pd.Series(values).groupby(groups, sort=False).median().to_numpy()
    return med[groups]


def _read_canonical_parquet(path: Path, source: str) -> tuple[pd.DataFrame, FileReport]:
    try:
        df = tr.conform(pd.read_parquet(path))
    except (ValueError, OSError, pa.ArrowException) as exc:
        raise UserInputError(f"{source}: not a canonical track table: {exc}") from None
    df["segment"] = np.int16(0)
    df["track_id"] = df["car_id"]
    rep = FileReport(path=source, segment=0, rows=len(df), rows_kept=len(df),
                     vehicles=int(df["car_id"].nunique()),
                     first_frame=int(df["frame"].min()) if len(df) else None,
                     last_frame=int(df["frame"].max()) if len(df) else None,
                     lanes_seen=sorted(int(v) for v in df["lane_id"].unique() if v >= 0))
    return df, rep


# ---------------------------------------------------------------------------------------------
# public entry points
def _lane_polygons(scenario):
    if scenario.lanes_path is None:
        return None, None
    return lane_polygons_cached(scenario.lanes_path), cache.file_fingerprint(scenario.lanes_path)


def read_file(path: str | Path, scenario, *, segment: int = 0, use_cache: bool = True):
    """One trajectory file → (canonical table, FileReport). Raises on errors, never on warnings."""
    path = Path(path)
    source = display_path(path)
    if not path.is_file():
        raise UserInputError(f"{source}: trajectory file not found")
    polygons, lanes_fp = _lane_polygons(scenario)
    key = None
    if use_cache:
        key = cache.cache_key(
            kind="citysim-file", file=cache.file_fingerprint(path), site=scenario.name,
            fps=scenario.fps,
            lanes=lanes_fp, georef=scenario.georef.describe(),
        )
        hit = cache.load(key)
        if hit is not None:
            df, meta = hit
            return _with_segment(df, segment), FileReport.from_meta(meta["report"], source, segment)
    if _is_canonical_parquet(path):
        df, rep = _read_canonical_parquet(path, source)
    else:
        arrays, header_warnings = _read_raw(path, source)
        df, rep = _convert(arrays, source, scenario, polygons, fit_georef=True)
        rep.warnings[:0] = header_warnings
    df = tr.conform(df, sort=False)
    df.attrs.update(site=scenario.name, source=source, fps=float(scenario.fps), frame="site")
    if key is not None:
        cache.store(key, df, {"report": rep.to_meta()})
    rep.segment = segment
    return _with_segment(df, segment), rep


def _with_segment(df: pd.DataFrame, segment: int) -> pd.DataFrame:
    if segment:
        df["segment"] = np.int16(segment)
        df["track_id"] = tr.make_track_id(segment, df["car_id"].to_numpy())
    return df


def read_tracks(source: str | Path, scenario, *, strict: bool = False, use_cache: bool = True):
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
        synthetic = any((d / "SYNTHETIC.md").is_file() for d in (source.parent, source.parent.parent))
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
    georef, ft_per_px = _combined_georef(scenario, reports)
    df.attrs.update(site=scenario.name, source=display_path(source), synthetic=bool(synthetic),
                    fps=float(scenario.fps), frame="site")
    report = ReadReport(display_path(source), scenario.name, reports, georef, ft_per_px, synthetic)
    if report.problems:
        log.warning("%s: %d data warning(s), first: %s", display_path(source),
                    len(report.problems), report.problems[0])
    for p in report.problems:
        log.debug("%s", p)
    return df, report


def _combined_georef(scenario, reports: list[FileReport]) -> tuple[Georeference, float | None]:
    """Scenario georeference with the pooled pixel scale and (when Lat/Lon) WGS84 fit."""
    georef = scenario.georef
    samples = [r.fit_sample for r in reports if r.fit_sample is not None]
    if samples:  # fit on the scenario's georef first: it holds the cached pyproj transformer
        s = np.concatenate(samples)
        georef = georef.fitted_to_wgs84(s[:, 0], s[:, 1], s[:, 2], s[:, 3])
    scales = [(r.ft_per_px, r.scale_fit) for r in reports if r.ft_per_px]
    ft_per_px = None
    if scales:
        ft_per_px = float(np.median([k for k, _ in scales]))
        worst = max((f for _, f in scales), key=lambda f: f.max_m)
        georef = georef.with_ft_per_px(ft_per_px, worst)
    return georef, ft_per_px
