"""Which CitySim columns the reader uses, and how a file's header maps onto them.

Columns are taken by name (aliases of :data:`~citysim_twin.io.schema.ALIASES` accepted; the
file's own spelling is kept to select by). Header errors: an empty header, duplicate columns,
missing required columns; header warnings: unknown columns (ignored) and schema columns that are
missing but not used.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from citysim_twin import tracks as tr
from citysim_twin.errors import Problem, UserInputError, display_path
from citysim_twin.geo import FT_TO_SITE
from citysim_twin.io.compressed import open_bounded
from citysim_twin.io.schema import ALIASES, CITYSIM_COLUMNS, LATLON_COLUMNS
from citysim_twin.units import MPH_TO_MS

CORNER_FT_COLUMNS: tuple[str, ...] = tuple(f"boundingBox{i}{a}ft" for i in range(1, 5) for a in "XY")
INTEGER_COLUMNS: tuple[str, ...] = ("frameNum", "carId", "laneId")
INTEGER_RANGES: dict[str, tuple[float, float]] = {
    "frameNum": (0, 2**31 - 1), "carId": (0, tr.TRACK_ID_STRIDE - 1), "laneId": (-np.inf, np.inf),
}
"""Valid range of each integer column (frameNum fits int32, carId fits a segment's id block)."""
RANGE_CHECKED: tuple[str, ...] = ("frameNum", "carId")
SITE_SCALE: dict[str, float] = {
    **{c: FT_TO_SITE[0] for c in ("carCenterXft", *CORNER_FT_COLUMNS) if c.endswith("Xft")},
    **{c: FT_TO_SITE[1] for c in ("carCenterYft", *CORNER_FT_COLUMNS) if c.endswith("Yft")},
    "speed": MPH_TO_MS,
}
"""Factors of the unit conversion: feet → site metres (y flipped), mph → m/s."""
USED_COLUMNS: tuple[str, ...] = (
    "frameNum", "carId", "carCenterX", "carCenterY", "carCenterXft", "carCenterYft",
    *CORNER_FT_COLUMNS, "speed", "course", "laneId",
)
"""Required columns: parsed, type-checked and converted."""
FT_FROM_PIXEL: dict[str, str] = {c: c[:-2] for c in USED_COLUMNS if c.endswith("ft")}
"""Feet column → its pixel column: a file without any feet column (the Hong Kong freeway files)
gets them as pixel × the scenario's k [ft/px] (:func:`~.convert.derive_missing`)."""
FROM_POSITIONS: tuple[str, ...] = ("speed",)
"""Used columns a file without feet columns may lack too (the Hong Kong freeway files): derived
from the box centres."""
COURSE_FROM: tuple[str, ...] = ("headX", "headY", "tailX", "tailY")
"""Pixel points a file without feet columns and without ``course`` gets its course from (the
direction tail → head, from image +X towards image +Y)."""
FIT_LATLON_COLUMNS: tuple[str, ...] = ("carCenterLat", "carCenterLon")
"""Optional columns read for the WGS84 fit."""
CANONICAL_MARKERS: frozenset[str] = frozenset({"x", "y", "heading", "frame"})
"""Columns that make a Parquet file a canonical track table rather than CitySim's schema."""


MAX_HEADER_CHARS = 1 << 20
"""Longest header line read [characters]: a line without end is not read whole."""


def header_columns(path: Path) -> list[str]:
    """The names of a CSV's (or compressed CSV's, :mod:`citysim_twin.io.compressed`) first line;
    raises when it cannot be read."""
    try:
        with io.TextIOWrapper(open_bounded(path), encoding="utf-8-sig", newline="") as fh:
            line = fh.readline(MAX_HEADER_CHARS)
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise UserInputError(f"{display_path(path)}: cannot read: {exc}") from None
    return next(csv.reader([line.rstrip("\r\n")]), [])


def map_columns(source: str, names: list[str]) -> tuple[dict[str, str], list[Problem], list[Problem]]:
    """Official name → file name, plus (errors, warnings) about the header."""
    errors: list[Problem] = []
    warnings: list[Problem] = []
    mapping: dict[str, str] = {}
    known = set(CITYSIM_COLUMNS)
    for name in names:  # file spelling kept: it is what the parsers select by
        official = ALIASES.get(name.strip(), name.strip())
        if official in mapping:
            errors.append(Problem(source, f"duplicate column (also given as '{mapping[official]}')",
                                  column=name))
        elif official in known:
            mapping[official] = name
        elif name.strip():
            warnings.append(Problem(source, "unknown column, ignored", column=name))
    no_feet = not any(c in mapping for c in FT_FROM_PIXEL)
    has_head_tail = all(c in mapping for c in COURSE_FROM)
    derived = [c for c in USED_COLUMNS if c not in mapping and no_feet and (
        c in FROM_POSITIONS or FT_FROM_PIXEL.get(c, "") in mapping
        or (c == "course" and has_head_tail))]
    for col in USED_COLUMNS:
        if col not in mapping and col not in derived:
            errors.append(Problem(source, "missing required column", column=col))
    if derived and not errors:
        warnings.append(Problem(source, "no column(s) " + ", ".join(derived) + ": feet from the "
                                "pixel columns at the site's scale, speed from the box centres"
                                + (", course from the tail and head points"
                                   if "course" in derived else "")))
    unused_missing = [c for c in CITYSIM_COLUMNS
                      if c not in mapping and c not in USED_COLUMNS and c not in LATLON_COLUMNS
                      and not (no_feet and (c.endswith("ft") or c == "heading"))]
    if unused_missing and not errors:
        warnings.append(Problem(source, "column(s) of the CitySim schema missing (not used): "
                                + ", ".join(unused_missing)))
    return mapping, errors, warnings


def check_header(source: str, names: list[str]) -> tuple[dict[str, str], list[Problem], list[Problem]]:
    """:func:`map_columns` of a header, with an empty header as its one error."""
    if not any(n.strip() for n in names):
        return {}, [Problem(source, "empty file: no header line")], []
    return map_columns(source, names)


def read_columns(mapping: dict[str, str]) -> dict[str, str]:
    """The part of a header mapping the reader parses: used columns, the centre Lat/Lon and,
    for a file without feet columns, the pixel columns they are derived from."""
    sources = {px for ft, px in FT_FROM_PIXEL.items() if ft not in mapping}
    if "course" not in mapping:
        sources |= set(COURSE_FROM)
    return {k: v for k, v in mapping.items()
            if k in USED_COLUMNS or k in FIT_LATLON_COLUMNS or k in sources}


def is_canonical_parquet(path: Path) -> bool:
    """Whether ``path`` is a Parquet canonical track table (see :data:`CANONICAL_MARKERS`)."""
    if path.suffix != ".parquet":
        return False
    try:
        names = set(pq.read_schema(path).names)
    except (OSError, pa.ArrowException):
        return False
    return CANONICAL_MARKERS <= names


def header_problems(path: str | Path) -> list[Problem]:
    """Errors in a trajectory file's header alone (missing, duplicate or unknown columns) — no
    site needed; ``[]`` when the header is usable or the file is a canonical track table."""
    path = Path(path)
    source = display_path(path)
    if path.suffix == ".parquet":
        if is_canonical_parquet(path):
            return []
        try:
            names = pq.read_schema(path).names
        except (OSError, pa.ArrowException) as exc:
            return [Problem(source, f"cannot read Parquet: {exc}")]
    else:
        names = header_columns(path)
    return check_header(source, names)[1]
