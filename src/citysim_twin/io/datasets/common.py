"""What every dataset reader shares: the recording it returns, fast column reads, class names.

A reader turns one recording of a published dataset into a :class:`DatasetRecording`: canonical
track columns (:mod:`citysim_twin.tracks`) in the **dataset's local metric frame** — right-handed,
metres, y up (highD's y-down image frame is flipped; NGSIM's feet become metres) — plus a
``vclass`` column (``car``, ``truck``, ``bus``, ``motorcycle``, ``bicycle``, ``pedestrian``, …),
the frame rate, where the local frame sits on the Earth when the dataset says so
(:class:`LocalGeoref`), its map (Lanelet2 file or lane markings) and signal files.
:mod:`citysim_twin.pipeline.datasets` then places that frame in a site (pseudo pixel frame,
scenario, lanes).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.csv as pacsv

from citysim_twin import tracks as tr
from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path

PEDESTRIAN_SIZE_M = 0.5
"""Box side [m] of a pedestrian whose size the dataset does not give (or gives as 0)."""
BICYCLE_SIZE_M = (1.8, 0.6)
"""(length, width) [m] of a bicycle whose size the dataset does not give."""
MOTORCYCLE_SIZE_M = (2.2, 0.8)
"""(length, width) [m] of a motorcycle whose size the dataset does not give."""

VRU_CLASSES = ("pedestrian", "bicycle", "motorcycle")
"""Road users kept with their class beside the vehicles (:data:`citysim_twin.tracks.VEHICLE_CLASSES`)."""

CLASS_ALIASES: dict[str, str] = {
    "car": "car", "van": "car", "passenger": "car", "auto": "car", "automobile": "car",
    "truck": "truck", "trailer": "truck", "truck_bus": "truck", "lorry": "truck",
    "bus": "bus",
    "motorcycle": "motorcycle", "motorbike": "motorcycle", "motorcyclist": "motorcycle",
    "tricycle": "motorcycle",
    "bicycle": "bicycle", "bike": "bicycle", "cyclist": "bicycle", "cycle": "bicycle",
    "pedestrian": "pedestrian", "ped": "pedestrian", "person": "pedestrian",
    "pedestrian/bicycle": "pedestrian", "pedestrain": "pedestrian",  # SinD's Format.md spelling
}
"""Dataset class spellings (lower case) → canonical class."""


def listed(names: list[str], most: int) -> str:
    """``names`` joined by commas, the first ``most`` only, then "…" (for messages)."""
    return ", ".join(names[:most]) + (", …" if len(names) > most else "")


def canonical_class(names) -> pd.Categorical:
    """Canonical class of each dataset class name (unknown names are kept, lower case), as a
    categorical (only the distinct names are looked at)."""
    cat = names if isinstance(names, pd.Categorical) else pd.Categorical(np.asarray(names,
                                                                                   dtype=object))
    mapped = [CLASS_ALIASES.get(str(v).strip().lower(), str(v).strip().lower())
              for v in cat.categories]
    uniq = list(dict.fromkeys(mapped))
    lookup = np.array([uniq.index(m) for m in mapped] + [-1], np.int64)
    codes = lookup[np.asarray(cat.codes, np.int64)]  # code -1 (missing) → the appended -1
    return pd.Categorical.from_codes(codes, categories=pd.Index(uniq, dtype=object))


def ids_from_labels(labels: pd.Categorical, base: int, source: str, column: str) -> np.ndarray:
    """``base + n`` for labels such as ``P12`` (the digits of each distinct label)."""
    digits = []
    for v in labels.categories:
        d = re.sub(r"\D", "", str(v))
        if not d:
            codes = np.asarray(labels.codes)
            row = int(np.flatnonzero(codes == list(labels.categories).index(v))[0]) + 1
            raise DataValidationError([Problem(source, f"{column} {v!r} has no number",
                                               row=row, column=column)])
        digits.append(base + int(d))
    lookup = np.array(digits + [base - 1], np.int64)
    return lookup[np.asarray(labels.codes, np.int64)]


def per_row(track_id: np.ndarray, keys: np.ndarray, values: np.ndarray, default) -> np.ndarray:
    """``values[i]`` of the row's ``keys[i] == track_id`` (hash lookup), ``default`` for ids not
    in ``keys``."""
    idx = pd.Index(keys).get_indexer(track_id)
    out = np.asarray(values)[np.maximum(idx, 0)]
    if (idx < 0).any():
        out = out.copy() if out.dtype != object else out
        out[idx < 0] = default
    return out


def default_size(vclass, length: np.ndarray, width: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
    """(length, width) [m] with the sizes a dataset leaves out (NaN or ≤ 0) filled by class:
    pedestrians :data:`PEDESTRIAN_SIZE_M` square, bicycles and motorcycles their defaults,
    anything else 4.5 m × 1.8 m."""
    length = np.array(length, dtype=np.float64)
    width = np.array(width, dtype=np.float64)
    defaults = {"pedestrian": (PEDESTRIAN_SIZE_M, PEDESTRIAN_SIZE_M), "bicycle": BICYCLE_SIZE_M,
                "motorcycle": MOTORCYCLE_SIZE_M}
    cat = vclass if isinstance(vclass, pd.Categorical) else pd.Categorical(vclass)
    codes = np.asarray(cat.codes)
    for arr, k in ((length, 0), (width, 1)):
        bad = ~(arr > 0)
        if bad.any():
            table = np.array([defaults.get(str(c), (4.5, 1.8))[k] for c in cat.categories]
                             + [(4.5, 1.8)[k]])
            arr[bad] = table[codes[bad]]
    return length, width


@dataclass(frozen=True)
class LocalGeoref:
    """Where a dataset's local metric frame sits on the Earth.

    ``crs``: the projected CRS the dataset publishes coordinates in (``EPSG:25832``…);
    ``offset``: CRS coordinates of the local origin (CRS units); ``rotation_rad``: angle of the
    local +x from the CRS +x, counter-clockwise; ``unit_m``: metres per CRS unit (0.3048006 for US
    survey feet); ``source``: where the numbers come from; ``rms_m``: residual of a fit (None when
    given, not fitted).
    """

    crs: str
    offset: tuple[float, float]
    rotation_rad: float = 0.0
    unit_m: float = 1.0
    source: str = ""
    rms_m: float | None = None

    def local_to_crs(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Local metres → CRS coordinates (CRS units)."""
        c, s = math.cos(self.rotation_rad), math.sin(self.rotation_rad)
        x = np.asarray(x, float) / self.unit_m
        y = np.asarray(y, float) / self.unit_m
        return self.offset[0] + c * x - s * y, self.offset[1] + s * x + c * y

    def anchor_wgs84(self, x: float, y: float) -> tuple[float, float, float]:
        """(lat, lon, compass bearing of local +x [deg]) at local point (x, y) [m]."""
        from pyproj import Geod, Transformer  # noqa: PLC0415 (heavy; only when georeferencing)

        to_wgs = Transformer.from_crs(self.crs, "EPSG:4326", always_xy=True)
        ex, ey = self.local_to_crs(np.array([x, x + 50.0]), np.array([y, y]))
        lon, lat = to_wgs.transform(ex, ey)
        az, _, _ = Geod(ellps="WGS84").inv(lon[0], lat[0], lon[1], lat[1])
        return float(lat[0]), float(lon[0]), float(az % 360.0)

    def describe(self) -> dict:
        return {"crs": self.crs, "offset": list(self.offset), "rotation_deg":
                math.degrees(self.rotation_rad), "unit_m": self.unit_m, "source": self.source,
                "rms_m": self.rms_m}


@dataclass
class LaneStrip:
    """A straight lane band of a freeway recording, an axis-aligned rectangle in local metres
    (y up): highD lanes run along x, NGSIM lanes along y."""

    x_min: float
    x_max: float
    y_low: float
    y_high: float
    direction: int  # +1: driving towards + (x for highD, y for NGSIM), -1: towards -


@dataclass
class DatasetRecording:
    """One recording of a dataset, read: canonical tracks in the dataset's local frame and what
    the dataset says about that frame, its map and its signals."""

    format: str
    name: str
    tracks: pd.DataFrame
    fps: float
    files: list[Path]
    rows_read: int
    georef: LocalGeoref | None = None
    map_file: Path | None = None
    map_projection: LocalGeoref | None = None
    lane_strips: list[LaneStrip] = field(default_factory=list)
    signal_files: list[Path] = field(default_factory=list)
    kind: str = "intersection"
    problems: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)

    def class_counts(self) -> dict[str, int]:
        """Road users per canonical class."""
        if self.tracks.empty:
            return {}
        per = self.tracks.groupby("track_id", sort=False)["vclass"].first()
        return {str(k): int(v) for k, v in per.value_counts().sort_index().items()}

    def describe(self) -> dict:
        return {"format": self.format, "name": self.name, "fps": self.fps,
                "files": [display_path(p) for p in self.files], "rows_read": self.rows_read,
                "georeference": self.georef.describe() if self.georef else None,
                "map": display_path(self.map_file) if self.map_file else None,
                "lane_strips": len(self.lane_strips),
                "signal_files": [display_path(p) for p in self.signal_files],
                "classes": self.class_counts(), "problems": list(self.problems),
                "kind": self.kind}


def concat_parts(parts: list[dict]) -> dict[str, np.ndarray]:
    """Column-wise concatenation of parsed parts (categoricals united, not made objects)."""
    out: dict = {}
    for key in parts[0]:
        values = [part[key] for part in parts]
        if isinstance(values[0], pd.Categorical):
            out[key] = pd.api.types.union_categoricals(
                [v if isinstance(v, pd.Categorical) else pd.Categorical(v) for v in values])
        else:
            out[key] = np.concatenate(values)
    return out


def take(values, order: np.ndarray):
    """``values[order]`` for arrays and categoricals."""
    return values.take(order) if isinstance(values, pd.Categorical) else values[order]


def read_columns(path: Path, columns: dict[str, str], *, optional: dict[str, str] | None = None,
                 what: str = "", fold_case: bool = False) -> dict[str, Any]:
    """Named columns of a CSV as numpy arrays (multithreaded Arrow parse of only those columns).

    ``columns``/``optional``: name → Arrow type (``"float64"``, ``"int64"``, ``"string"``). A
    missing required column, a bad value or an unreadable file raises ``DataValidationError``
    naming the file (and Arrow's row/column). ``fold_case``: a header name matches whatever its
    case (the result keeps the asked-for names).
    """
    optional = optional or {}
    source = display_path(path)
    try:
        header = _header(path)
    except OSError as exc:
        raise UserInputError(f"{source}: cannot read ({exc.strerror or exc})") from None
    if fold_case:
        actual = {h.lower(): h for h in header}
        rename = {actual[c.lower()]: c for c in [*columns, *optional] if c.lower() in actual}
        header = [rename.get(h, h) for h in header]
    else:
        rename = {}
    if not any(header):
        raise DataValidationError([Problem(source, f"empty file: no header line of a "
                                           f"{what or 'dataset'} file")])
    missing = [c for c in columns if c not in header]
    if missing:
        found = "".join(ch if ch.isprintable() else "?" for ch in ", ".join(header[:30]))[:300]
        raise DataValidationError([Problem(source, f"missing column(s) {', '.join(missing)} of "
                                           f"a {what or 'dataset'} file (found: {found})")])
    dupes = sorted({c for c in header if header.count(c) > 1})
    if dupes:
        raise DataValidationError([Problem(source, f"duplicate column(s) {', '.join(dupes)}")])
    wanted = {**columns, **{k: v for k, v in optional.items() if k in header}}
    types = {k: pa.dictionary(pa.int32(), pa.string()) if v == "string" else pa.type_for_alias(v)
             for k, v in wanted.items()}
    try:
        table = pacsv.read_csv(
            path,
            read_options=pacsv.ReadOptions(use_threads=True, block_size=1 << 22,
                                           **({"column_names": header, "skip_rows": 1}
                                              if rename else {})),
            parse_options=pacsv.ParseOptions(),
            convert_options=pacsv.ConvertOptions(include_columns=list(wanted), column_types=types,
                                                 strings_can_be_null=True),
        )
    except pa.ArrowInvalid as exc:
        raise DataValidationError([Problem(source, f"unreadable value: {exc}")]) from None
    out: dict[str, Any] = {}
    if any(v == "string" for v in wanted.values()):
        table = table.unify_dictionaries()
    for name in wanted:
        col = table.column(name)
        if wanted[name] == "string":
            enc = col.combine_chunks() if col.num_chunks else pa.array([], col.type)
            out[name] = pd.Categorical.from_codes(
                enc.indices.fill_null(-1).to_numpy(zero_copy_only=False).astype(np.int64),
                categories=pd.Index([str(v) for v in enc.dictionary.to_pylist()], dtype=object))
        elif col.null_count:
            out[name] = col.to_numpy(zero_copy_only=False).astype(np.float64)
        else:
            out[name] = col.to_numpy()
    return out


def _header(path: Path) -> list[str]:
    with open(path, "rb") as fh:
        line = fh.readline(1 << 16).decode("utf-8-sig", errors="replace")
    return [c.strip().strip('"') for c in line.rstrip("\r\n").split(",")]


def header_of(path: Path) -> list[str]:
    """The column names of a CSV file's first line ([] when unreadable)."""
    try:
        return _header(path)
    except OSError:
        return []


def heading_from_motion(track_id: np.ndarray, x: np.ndarray, y: np.ndarray, *, lag: int = 1,
                        min_step_m: float = 0.05) -> np.ndarray:
    """Heading [rad] of each row from the track's own motion (rows grouped by track, in time
    order): the direction from ``lag`` samples before to ``lag`` after (clipped at the track's
    ends), carried over where the road user stands still (displacement under ``min_step_m``);
    NaN for a track that never moves."""
    n = len(x)
    if n == 0:
        return np.zeros(0)
    track_id = np.asarray(track_id)
    starts = np.flatnonzero(np.r_[True, track_id[1:] != track_id[:-1]])
    ends = np.r_[starts[1:], n]
    first = np.repeat(starts, ends - starts)
    last = np.repeat(ends - 1, ends - starts)
    i = np.arange(n)
    ahead = np.minimum(i + lag, last)
    behind = np.maximum(i - lag, first)
    dx, dy = x[ahead] - x[behind], y[ahead] - y[behind]
    moving = np.hypot(dx, dy) >= min_step_m
    h = pd.Series(np.where(moving, np.arctan2(dy, dx), np.nan))
    groups = pd.Series(track_id)
    return h.groupby(groups, sort=False).ffill().groupby(groups, sort=False).bfill().to_numpy()


def wrap(a: np.ndarray) -> np.ndarray:
    """Angle [rad] wrapped into (−π, π]."""
    out = np.mod(np.asarray(a, float) + np.pi, 2 * np.pi) - np.pi
    out[out == -np.pi] = np.pi
    return out


def assemble(*, frame: np.ndarray, car_id: np.ndarray, x: np.ndarray, y: np.ndarray,
             heading: np.ndarray, speed: np.ndarray, length: np.ndarray, width: np.ndarray,
             vclass, fps: float, frame0: int | None = None,
             extra: dict[str, np.ndarray] | None = None, source: str | None = None
             ) -> pd.DataFrame:
    """The canonical table (plus ``vclass``) of parsed columns; ``t = (frame − frame0) / fps``
    (``frame0``: the recording's first frame). Sorted by (track, frame) only when not already;
    then two rows of one road user in one frame are refused (naming ``source``)."""
    frame = np.asarray(frame, np.int64)
    f0 = int(frame.min()) if frame0 is None and len(frame) else (frame0 or 0)
    car = np.asarray(car_id, np.int64)
    df = pd.DataFrame({
        "t": (frame - f0) / float(fps),
        "frame": (frame - f0).astype(np.int32),
        "segment": np.zeros(len(frame), np.int16),
        "track_id": car,
        "car_id": car,
        "x": np.asarray(x, np.float64),
        "y": np.asarray(y, np.float64),
        "heading": wrap(np.asarray(heading, np.float64)),
        "speed": np.asarray(speed, np.float64),
        "length": np.asarray(length, np.float32),
        "width": np.asarray(width, np.float32),
        "lane_id": np.full(len(frame), -1, np.int32),
        "vclass": vclass if isinstance(vclass, pd.Categorical) else pd.Categorical(
            np.asarray(vclass, dtype=object)),
        **(extra or {}),
    })
    ordered = len(df) < 2 or bool(np.all(
        (car[1:] > car[:-1]) | ((car[1:] == car[:-1]) & (frame[1:] > frame[:-1]))))
    df = tr.conform(df, sort=not ordered)
    if not ordered and source is not None:
        c, f = df["car_id"].to_numpy(), df["frame"].to_numpy()
        dup = np.flatnonzero((c[1:] == c[:-1]) & (f[1:] == f[:-1]))
        if len(dup):
            raise DataValidationError([
                Problem(source, f"two rows of road user {int(c[d])} in frame {int(f[d]) + f0}")
                for d in dup[:5]])
    return df


def per_track_median(track_id: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Each row's track median of ``values`` (rows grouped by track)."""
    s = pd.Series(values)
    return s.groupby(track_id, sort=False).transform("median").to_numpy()
