"""What a read found: per-file :class:`FileReport`, the whole :class:`ReadReport`, and the helper
that turns rows at fault into :class:`~citysim_twin.errors.Problem` lists.

Errors are raised (:class:`~citysim_twin.errors.DataValidationError`), never reported here; the
reports carry the warnings, the fitted pixel scale [ft/px] and georeference, and where the
georeference came from (:data:`GEOREF_FITTED` or :data:`GEOREF_ESTIMATE`).
"""

from __future__ import annotations

import base64
from dataclasses import asdict, dataclass, field

import numpy as np

from citysim_twin.errors import Problem
from citysim_twin.geo import Georeference, GeorefFit
from citysim_twin.units import FT_TO_M

MAX_LISTED = 20
"""Problems of one kind listed per file before a summary line."""
GEOREF_FITTED = "fitted"
"""``georef_source`` when the pixel scale or the WGS84 fit came from the data."""
GEOREF_ESTIMATE = "scenario estimate"
"""``georef_source`` when the scenario's georeference was used as it is."""


def row_problems(source: str, rows: np.ndarray, column: str | None, message: str,
                 limit: int = MAX_LISTED) -> list[Problem]:
    """One problem per (1-based) row up to ``limit``, then one summary line."""
    rows = np.asarray(rows)
    out = [Problem(source, message, int(r), column) for r in rows[:limit]]
    if len(rows) > limit:
        out.append(Problem(source, f"{message}: {len(rows) - limit} more row(s) like this",
                           None, column))
    return out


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
    gaps_split: int = 0  # gaps where the track was cut in two (:mod:`.gaps`)
    duplicates_exact: int = 0  # exact duplicate rows dropped (:mod:`.duplicates`)
    duplicates_conflicting: int = 0  # conflicting duplicate rows dropped
    warnings: list[Problem] = field(default_factory=list)
    cached: bool = False
    fit_sample: np.ndarray | None = field(default=None, repr=False)  # (n, 4) x, y, lon, lat

    def describe(self) -> dict:
        """JSON-friendly summary (warnings as text, no fit sample)."""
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
        """What the Parquet cache stores: :meth:`describe` with structured warnings and the
        fit sample (base64 of little-endian float64: JSON lists parse 10x slower)."""
        out = self.describe()
        out["warnings"] = [asdict(p) for p in self.warnings]
        if self.fit_sample is not None:
            sample = np.ascontiguousarray(self.fit_sample, "<f8")
            out["fit_sample"] = base64.b64encode(sample.tobytes()).decode("ascii")
        else:
            out["fit_sample"] = None
        return out

    @classmethod
    def from_meta(cls, meta: dict, path: str, segment: int) -> FileReport:
        """The report of a cache entry (``cached=True``), for ``path`` as segment ``segment``."""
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
    """Summary of a read: files, warnings (``problems``), fitted scale and georeference.

    ``georef_source`` says where :attr:`georef` came from: :data:`GEOREF_FITTED` when the pixel
    scale or the WGS84 fit was fitted to the data, else :data:`GEOREF_ESTIMATE`.
    """

    source: str
    site: str
    files: list[FileReport]
    georef: Georeference
    ft_per_px: float | None
    synthetic: bool = False
    georef_source: str = GEOREF_ESTIMATE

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
            "georef_source": self.georef_source,
            "files": [f.describe() for f in self.files],
            "problems": [str(p) for p in self.problems],
        }

    def to_dict(self) -> dict:
        """The same JSON-friendly summary as :meth:`describe`."""
        return self.describe()
