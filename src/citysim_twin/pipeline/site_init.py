"""The ``site init`` job: a scenario file for a site the package does not ship, from its data.

From a CitySim-format folder (``Trajectories/<Name>-NN.csv`` or the files themselves) it decides
every key it can and says how: the frame size (the smallest standard CitySim frame holding the
data's pixel extent, or the extent itself), the frame rate (a time column when there is one,
else CitySim's 30 fps), the pixel scale [px/m] (the px and ft columns, fitted as the reader does),
the georeference (fitted from the Lat/Lon columns by the reader, written as the frame centre's
position and image +X bearing, with the residual of the written file against the data; or
``--origin``/``--bearing``), the file patterns that match the files there, the kind of site
(:func:`classify_kind`: the heading distribution and the vehicles' turning, and the lane layout
when a lane file is given), the lanes source (the ``--lanes`` file, or "inferred from tracks")
and the signal column mapping of a signal CSV (the signal readers' format detection). What it
could not decide goes into ``report["undecided"]`` with the reason. The TOML is checked with the
scenario reader before it is written (atomically); every path in it is relative to it.
"""

from __future__ import annotations

import csv
import fnmatch
import json
import logging
import math
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import polars as pl

from citysim_twin.errors import (
    CitySimTwinError,
    DataValidationError,
    Problem,
    UserInputError,
    display_path,
)
from citysim_twin.fileio import atomic_write_text
from citysim_twin.geo import GeorefFit, fit_ft_per_px
from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.citysim.columns import header_columns
from citysim_twin.io.citysim.discovery import SKIP_NAMES
from citysim_twin.io.citysim.parse import read_raw
from citysim_twin.io.lanes import load_lane_polygons
from citysim_twin.io.signals import DURATION_COLUMN, START_COLUMN, detect_signal_format, read_signals
from citysim_twin.pipeline.common import JobResult, check_name, check_out_root
from citysim_twin.scenario import (
    DEFAULT_SIGNAL_COLUMNS,
    DEFAULT_TRAJECTORY_PATTERNS,
    LANES_FROM_FILE,
    LANES_INFERRED,
    Scenario,
    SignalFormat,
    parse_scenario,
)
from citysim_twin.scenario.schema import Problems, read_table
from citysim_twin.units import CITYSIM_FPS, FT_TO_M

log = logging.getLogger(__name__)

STANDARD_FRAMES: tuple[tuple[int, int], ...] = ((3840, 2160), (4096, 2160), (5120, 2880))
"""CitySim's frame sizes [px] (intersections, Intersection C, freeways), smallest first."""
TRAJECTORY_SUFFIXES = (".csv.gz", ".csv", ".parquet")
SEGMENT_PATTERNS = dict(zip((".csv", ".csv.gz", ".parquet"), DEFAULT_TRAJECTORY_PATTERNS,
                            strict=True))
"""The default ``<Name>-NN`` pattern of each suffix."""
SEGMENT_NAME = re.compile(r"^.+-\d\d(\.csv|\.csv\.gz|\.parquet)$")
SIGNAL_NAME = ("*[Ss]ignal*", "*[Tt]iming*")
SIGNAL_PATTERNS = ("*[Ss]ignal*.csv", "*[Tt]iming*.csv")
TIME_COLUMNS = ("time", "t", "timestamp", "time_s", "Time", "Timestamp")
"""Column names of a time [s] column in converted (non-CitySim) recordings."""
MAX_FRAME_PX = 65536
"""Largest |centre pixel| [px] of a recording whose frame is sized from its data (16K video is
16384 px wide; a converted dataset's pseudo frame at 10 px/m spans at most about 40 000 px)."""
FALLBACK_PX_PER_M = 23.4
"""Scale estimate when the files give none: Intersection A's (120 m altitude, 3840 px)."""
MAX_GEOREF_RMS_M = 0.5
"""Largest rms [m] between the data's Lat/Lon and the written georeference without a note."""
MAX_SCALE_RESIDUAL_M = 0.5
"""Largest feet-vs-pixels residual [m] of the scale fit without a note."""
STATE_WORDS = {"r": "r", "y": "y", "g": "g", "R": "r", "Y": "y", "G": "g", "red": "r",
               "yellow": "y", "amber": "y", "green": "g", "RED": "r", "YELLOW": "y", "GREEN": "g"}
"""Signal state codes understood without asking the user (digits are not: no convention)."""

# kind classification (see classify_kind)
STEP_M = 10.0
"""Arc length between the points whose direction changes are summed [m] (noise ≈ σ/STEP)."""
MOVING_MS = 1.0
"""Rows slower than this [m/s] (parked, queued) are left out: their jitter is no turning."""
SAMPLE_S = 0.5
"""One row per this many seconds of a vehicle is used."""
SMOOTH_S = 1.0
"""Window of the centred moving mean of positions before the turning is summed [s]."""
MIN_TRAVEL_M = 25.0
"""Vehicles that travel less are not used (parked, or barely seen)."""
STRAIGHT_DEG, TURN_DEG, CIRCLE_DEG = 30.0, 55.0, 150.0
"""Total turning [deg] of a vehicle: below STRAIGHT it drove straight; from TURN a turn; above
CIRCLE it went (part way) round a circle (a roundabout's through and left movements)."""


@dataclass(frozen=True)
class SiteInitJob:
    """``folder``: the recording (CitySim folder, its ``Trajectories/`` or the files' folder);
    ``name``: the site name (``<out>/<name>.toml``); ``osm`` / ``lanes`` / ``signals``: optional
    files (OSM extract, CitySim lane .npy, signal CSV); ``origin`` (lat, lon) [deg] and
    ``bearing_deg`` (compass bearing of image +X) when the data has no Lat/Lon; ``force``:
    overwrite an existing file."""

    folder: str | Path
    name: str
    osm: str | Path | None = None
    lanes: str | Path | None = None
    signals: str | Path | None = None
    out: str | Path = "."
    origin: tuple[float, float] | None = None
    bearing_deg: float | None = None
    force: bool = False


@dataclass
class SiteInitResult(JobResult):
    """``report``: decisions (key → value and how), ``undecided`` (key and why), figures;
    ``outputs = {"scenario": <out>/<name>.toml}``; ``scenario`` the written file, loaded."""

    scenario: Scenario | None = None
    text: str = ""


@dataclass
class _Notes:
    decided: dict[str, dict] = field(default_factory=dict)
    undecided: list[dict] = field(default_factory=list)
    comments: dict[str, str] = field(default_factory=dict)

    def decide(self, key: str, value: Any, how: str, comment: str | None = None) -> None:
        self.decided[key] = {"value": value, "how": how}
        self.comments[key] = comment or how

    def cannot(self, key: str, why: str) -> None:
        self.undecided.append({"key": key, "why": why})


def site_init(job: SiteInitJob) -> SiteInitResult:
    """Write ``<out>/<name>.toml`` for the recording in ``job.folder`` (see the module doc)."""
    name = check_name(job.name, "--name")
    folder = Path(job.folder)
    if not folder.is_dir():
        raise UserInputError(f"{display_path(folder)}: not a folder (give the recording's folder)")
    out = check_out_root(job.out)
    target = out / f"{name}.toml"
    if target.exists() and not job.force:
        raise UserInputError(f"{display_path(target)} exists; give --force to overwrite it")
    if job.bearing_deg is not None and job.origin is None:
        raise UserInputError("--bearing needs --origin LAT,LON")
    here = target.resolve().parent
    notes = _Notes()
    site_dir = folder.parent if folder.name == "Trajectories" else folder

    traj_dir, files = trajectory_files(folder)
    patterns = patterns_for(files)
    notes.decide("data.trajectory_patterns", list(patterns),
                 f"the names of the {len(files)} trajectory file(s) in {display_path(traj_dir)}")
    scan = scan_files(files)
    width, height, frame_how = frame_size(scan)
    notes.decide("frame.width_px", width, frame_how)
    notes.decide("frame.height_px", height, frame_how)
    if not frame_how.startswith("the smallest standard"):
        notes.cannot("frame.width_px", "the pixel extent fits no standard CitySim frame: the frame "
                                       "is the extent rounded up; give the real frame size")
    fps, fps_how = frame_rate(files)
    notes.decide("frame.fps", fps, fps_how)
    if fps_how.startswith("no time column"):
        notes.cannot("frame.fps", "CitySim files carry no time column; 30 fps is CitySim's rate "
                                  "(check it for a recording from another source)")
    px_per_m, scale_fit = pixel_scale(scan, notes)

    polygons = None
    lanes_entry: dict[str, Any] = {"source": LANES_INFERRED}
    if job.lanes is not None:
        lanes_path = Path(job.lanes)
        polygons = load_lane_polygons(lanes_path, frame_size_px=(width, height))
        if not polygons:
            raise UserInputError(f"{display_path(lanes_path)}: the lane file holds no polygon "
                                 "(leave --lanes out to infer the lanes from the tracks)")
        lanes_entry = {"file": _rel(lanes_path, here), "count": len(polygons),
                       "source": LANES_FROM_FILE}
        notes.decide("lanes.file", lanes_entry["file"], f"--lanes ({len(polygons)} polygons)")
    else:
        notes.decide("lanes.source", LANES_INFERRED, "no --lanes file: lanes are inferred from "
                     "the tracks (citysim-twin lanes infer)")

    signal = signal_section(job.signals, traj_dir, site_dir, here, notes)

    latlon = scan["latlon"]
    if job.origin is not None:
        origin, bearing = job.origin, float(job.bearing_deg or 0.0)
        geo_how = "--origin/--bearing"
        if latlon is not None:
            geo_how += " (the Lat/Lon columns of the data are not used)"
    elif latlon is not None:
        origin, bearing, geo_how = (float(latlon[0]), float(latlon[1])), 0.0, "provisional"
    else:
        origin, bearing, geo_how = (0.0, 0.0), 0.0, "unknown"
        notes.cannot("georeference.origin_lat", "no Lat/Lon columns in the data and no --origin "
                     "LAT,LON --bearing DEG: the site is placed at 0, 0 (build --osm, export and "
                     "cosim need its real position)")
    geo = {"origin_lat": origin[0], "origin_lon": origin[1], "image_x_bearing_deg": bearing,
           "anchor_px": [width / 2, height / 2], "approximate": True, "note": ""}

    def raw_of(geo: dict, kind: str) -> dict:
        return scenario_tables(name=name, repo=site_dir.resolve().name, kind=kind, width=width,
                               height=height, fps=fps, px_per_m=px_per_m, patterns=patterns,
                               recording=_rel(folder, here), lanes=lanes_entry, signal=signal,
                               geo=geo, osm=_rel(Path(job.osm), here) if job.osm else None)

    provisional = parse_scenario(target, raw_of(geo, "intersection"))
    try:
        tracks, report = read_tracks(folder, provisional)
    except DataValidationError as exc:
        raise DataValidationError(exc.problems) from None
    fitted = report.georef.fit if job.origin is None else None
    if fitted is not None:
        g = report.georef
        lon_c, lat_c = g.site_to_wgs84(*g.px_to_site(width / 2, height / 2))
        geo.update(origin_lat=round(float(lat_c), 8), origin_lon=round(float(lon_c), 8),
                   image_x_bearing_deg=round(float(g.site_heading_to_bearing(0.0)), 4),
                   approximate=False)
        geo_how = (f"fitted from the Lat/Lon columns ({fitted.n_points} points, fit rms "
                   f"{fitted.rms_m:.3f} m): the frame centre's position and image +X's bearing")
    elif geo_how == "provisional":
        geo_how = "median of the Lat/Lon columns (too little spread to fit a rotation)"
        notes.cannot("georeference.image_x_bearing_deg", "the Lat/Lon points do not determine a "
                     "rotation; image +X is assumed north: give --origin and --bearing")
    geo["note"] = geo_how
    notes.decide("georeference.origin_lat", geo["origin_lat"], geo_how)
    notes.decide("georeference.image_x_bearing_deg", geo["image_x_bearing_deg"], geo_how)

    kind, evidence = classify_kind(tracks, polygons)
    if kind is None:
        kind = "intersection"
        notes.cannot("site.kind", f"the tracks do not tell ({evidence['reason']}); "
                     "\"intersection\" written: correct it if needed")
    notes.decide("site.kind", kind, evidence["reason"])

    raw = raw_of(geo, kind)
    residual = georef_residual(parse_scenario(target, raw), report) if fitted is not None else None
    if residual is not None:
        log.info("%s: residual of the written georeference: rms %.3f m", name, residual["rms_m"])
        if residual["rms_m"] > MAX_GEOREF_RMS_M:
            notes.cannot("georeference.origin_lat", f"the Lat/Lon columns disagree with the feet "
                         f"columns by rms {residual['rms_m']:.2f} m (> {MAX_GEOREF_RMS_M:g} m): "
                         "check both (files of another site mixed in?)")
    text = render_toml(raw, notes, name=name, folder=folder)
    scenario = parse_scenario(target, _loads(text, target))
    atomic_write_text(target, text)
    out_report = {
        "scenario": str(target),
        "name": name,
        "recording": str(folder),
        "files": [str(f) for f in files],
        "rows": int(len(tracks)),
        "vehicles": int(tracks["track_id"].nunique()),
        "pixel_extent_px": scan["extent"],
        "scale": {"px_per_m": px_per_m,
                  "fit": None if scale_fit is None else scale_fit.__dict__},
        "georeference": {k: geo[k] for k in ("origin_lat", "origin_lon", "image_x_bearing_deg",
                                             "approximate")}
        | {"source": geo_how, "residual_m": residual},
        "kind": kind,
        "kind_evidence": evidence,
        "lanes_source": lanes_entry["source"],
        "signals": signal.get("report") if signal else None,
        "decided": notes.decided,
        "undecided": notes.undecided,
    }
    return SiteInitResult(out_report, {"scenario": target}, scenario=scenario, text=text)


# ---- files ----------------------------------------------------------------------------------
def _is_trajectory_name(name: str) -> bool:
    return (name.endswith(TRAJECTORY_SUFFIXES)
            and not any(fnmatch.fnmatch(name, p) for p in SKIP_NAMES)
            and not any(fnmatch.fnmatch(name, p) for p in SIGNAL_NAME))


def trajectory_files(folder: Path) -> tuple[Path, list[Path]]:
    """(folder holding them, sorted trajectory files) of a recording folder: its
    ``Trajectories/`` or the folder itself; skips ``._*``, ``*_located.csv``, ``metadata.csv``
    and signal logs."""
    for where in (folder / "Trajectories", folder):
        if where.is_dir():
            files = sorted(p for p in where.iterdir() if p.is_file() and _is_trajectory_name(p.name))
            if files:
                return where, files
    raise UserInputError(f"{display_path(folder)}: no trajectory file (.csv, .csv.gz, .parquet) "
                         "in it or in its Trajectories/ folder")


def patterns_for(files: list[Path]) -> tuple[str, ...]:
    """Glob patterns matching ``files``: the default ``<Name>-NN`` pattern of each suffix found,
    or ``*<suffix>`` for names not in that form."""
    out: list[str] = []
    for f in files:
        suffix = next(s for s in TRAJECTORY_SUFFIXES if f.name.endswith(s))
        pattern = SEGMENT_PATTERNS[suffix] if SEGMENT_NAME.match(f.name) else f"*{suffix}"
        if pattern not in out:
            out.append(pattern)
    return tuple(out)


def scan_files(files: list[Path]) -> dict:
    """Pixel extent, rows, the pixel/feet pairs and the median Lat/Lon of the files' raw columns
    (the used columns only; nothing converted)."""
    xs, ys, fx, fy, lat, lon = [], [], [], [], [], []
    rows = 0
    for path in files:
        frame, _ = read_raw(path, display_path(path))
        _check_pixel_extent(path, frame)
        rows += frame.height
        take = frame.gather_every(max(1, frame.height // 50_000))
        xs.append(take.get_column("carCenterX").to_numpy())
        ys.append(take.get_column("carCenterY").to_numpy())
        fx.append(take.get_column("carCenterXft").to_numpy())
        fy.append(take.get_column("carCenterYft").to_numpy())
        if "carCenterLat" in take.columns and "carCenterLon" in take.columns:
            lat.append(take.get_column("carCenterLat").to_numpy())
            lon.append(take.get_column("carCenterLon").to_numpy())
    x, y = np.concatenate(xs), np.concatenate(ys)
    if rows == 0:
        raise UserInputError(f"{display_path(files[0])}: no data rows (a header only)")
    ok = np.isfinite(x) & np.isfinite(y)
    if not ok.any():
        raise UserInputError(f"{display_path(files[0])}: no finite carCenterX/carCenterY value")
    extent = [float(x[ok].min()), float(y[ok].min()), float(x[ok].max()), float(y[ok].max())]
    latlon = None
    if lat:
        la, lo = np.concatenate(lat), np.concatenate(lon)
        good = (np.isfinite(la) & np.isfinite(lo) & (np.abs(la) <= 90) & (np.abs(lo) <= 180)
                & ((la != 0) | (lo != 0)))
        if good.sum() >= 2:
            latlon = (float(np.median(la[good])), float(np.median(lo[good])))
    return {"extent": extent, "rows": rows, "px": np.r_[x, y], "ft": np.r_[np.concatenate(fx),
            np.concatenate(fy)], "latlon": latlon}


def _check_pixel_extent(path: Path, frame: pl.DataFrame) -> None:
    """Refuse centre pixels beyond ±:data:`MAX_FRAME_PX` (the frame is sized from the extent:
    one absurd cell would make it 10³⁰⁰ px), naming the file, rows and column."""
    problems = []
    for column in ("carCenterX", "carCenterY"):
        v = frame.get_column(column).cast(pl.Float64).to_numpy()
        bad = np.flatnonzero(np.isfinite(v) & (np.abs(v) > MAX_FRAME_PX))
        problems += [Problem(display_path(path), f"{v[i]:.6g} px is beyond ±{MAX_FRAME_PX} px, "
                             "the largest frame a recording may have (the frame is sized from "
                             "the data's extent)", row=int(i) + 1, column=column)
                     for i in bad[:5]]
    if problems:
        raise DataValidationError(problems)


def frame_size(scan: dict) -> tuple[int, int, str]:
    """(width, height) [px] and how: the smallest standard CitySim frame holding the pixel
    extent, else the extent rounded up to 16 px."""
    x0, y0, x1, y1 = scan["extent"]
    where = f"the data's pixel extent (x {x0:.0f}..{x1:.0f}, y {y0:.0f}..{y1:.0f})"
    if x0 >= 0 and y0 >= 0:
        for w, h in STANDARD_FRAMES:
            if x1 <= w and y1 <= h:
                return w, h, f"the smallest standard CitySim frame holding {where}"
    w, h = (int(math.ceil(max(v, 1.0) / 16.0) * 16) for v in (x1, y1))
    return w, h, f"{where}, rounded up to 16 px"


def frame_rate(files: list[Path]) -> tuple[float, str]:
    """The frame rate [1/s] from a time column against frameNum (CSV files), else CitySim's."""
    for path in files:
        if path.suffix != ".csv":
            continue
        names = header_columns(path)
        time_col = next((c for c in TIME_COLUMNS if c in names), None)
        frame_col = next((c for c in ("frameNum", "frameNUM") if c in names), None)
        if time_col is None or frame_col is None:
            continue
        df = pl.read_csv(path, columns=[frame_col, time_col], infer_schema_length=1000)
        f = df.get_column(frame_col).cast(pl.Float64).to_numpy()
        t = df.get_column(time_col).cast(pl.Float64, strict=False).to_numpy()
        ok = np.isfinite(f) & np.isfinite(t)
        if ok.sum() >= 2 and np.ptp(f[ok]) > 0:
            slope = np.polyfit(f[ok], t[ok], 1)[0]
            if slope > 0:
                fps = round(1.0 / float(slope), 3)
                return fps, f"fitted from {frame_col} against {time_col} in {path.name}"
    return CITYSIM_FPS, "no time column: CitySim's 30 frames per second"


def pixel_scale(scan: dict, notes: _Notes) -> tuple[float, GeorefFit | None]:
    """The pixel scale [px/m] from the centre's px and ft columns (median ratio)."""
    try:
        ft_per_px, fit = fit_ft_per_px(scan["px"], scan["ft"])
    except ValueError as exc:
        notes.cannot("scale.estimate_px_per_m", f"{exc}; {FALLBACK_PX_PER_M} px/m assumed")
        notes.decide("scale.estimate_px_per_m", FALLBACK_PX_PER_M, "assumed (no px/ft pair)")
        return FALLBACK_PX_PER_M, None
    px_per_m = round(1.0 / (ft_per_px * FT_TO_M), 6)
    if fit.max_m > MAX_SCALE_RESIDUAL_M:
        notes.cannot("scale.estimate_px_per_m", f"feet are not pixels times one constant: max "
                     f"residual {fit.max_m:.2f} m (> {MAX_SCALE_RESIDUAL_M:g} m; files of "
                     "different sites or scales mixed?)")
    notes.decide("scale.estimate_px_per_m", px_per_m,
                 f"fitted from the px and ft columns ({fit.n_points} values, median ft/px "
                 f"{ft_per_px:.6g}, max residual {fit.max_m * 1000:.1f} mm)")
    return px_per_m, fit


def _rel(path: Path, here: Path) -> str:
    """``path`` relative to the scenario's folder ``here`` (POSIX separators)."""
    return Path(os.path.relpath(path.resolve(), here)).as_posix()


# ---- signals --------------------------------------------------------------------------------
def signal_section(signals: str | Path | None, traj_dir: Path, folder: Path, here: Path,
                   notes: _Notes) -> dict:
    """The ``[signals]`` table (and ``report``) of the signal CSV given or found in the folder;
    ``{}`` without one."""
    path = Path(signals) if signals is not None else None
    how = "--signals"
    if path is None:
        found = sorted(p for p in folder.rglob("*") if p.is_file()
                       and any(fnmatch.fnmatch(p.name, pat) for pat in SIGNAL_PATTERNS)
                       and not any(fnmatch.fnmatch(p.name, s) for s in SKIP_NAMES))
        if not found:
            return {}
        path, how = found[0], f"found in the recording folder ({len(found)} file(s))"
    if not path.is_file():
        raise UserInputError(f"{display_path(path)}: signal file not found (--signals)")
    fmt_name = detect_signal_format(path)
    entry: dict[str, Any] = {"file": _rel(path, here), "format": fmt_name}
    table: dict[str, Any] = {}
    if fmt_name == "citysim":
        table = citysim_signal_mapping(path, notes)
    try:
        problems = Problems(path, "signal mapping")
        fmt = read_table(SignalFormat, table, "signals", problems)
        problems.raise_if_any()
        source = read_signals(path, fmt, format_name=fmt_name)
        entry |= {"events": len(source.log), "read": True}
        notes.decide("signals", table or "defaults", f"{how}: {fmt_name} format, "
                     f"{len(source.log)} events read with this mapping")
    except (CitySimTwinError, TypeError, ValueError) as exc:
        entry |= {"read": False, "error": str(exc).splitlines()[0]}
        notes.cannot("signals", f"{display_path(path)} could not be read with the mapping found: "
                     f"{entry['error']}")
    patterns = [p for p in SIGNAL_PATTERNS if fnmatch.fnmatch(path.name, p)]
    if path.resolve().is_relative_to(folder.resolve()) and not patterns:
        patterns = [path.name]
    return {"table": table, "file": entry["file"], "patterns": patterns, "report": entry}


def citysim_signal_mapping(path: Path, notes: _Notes) -> dict:
    """``[signals]`` keys for an interval CSV: its movement columns and state codes."""
    with path.open(encoding="utf-8-sig", newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return {}
    header = [h.strip() for h in rows[0]]
    others = [h for h in header if h and h not in (START_COLUMN, DURATION_COLUMN)]
    codes = sorted({c.strip() for r in rows[1:] for c in r[2:] if c.strip()})
    table: dict[str, Any] = {}
    if len(others) == 1:  # one state-string column
        table = {"layout": "string", "string_column": others[0]}
        codes = sorted({ch for r in rows[1:] if len(r) > 2 for ch in r[2].strip()})
    elif set(DEFAULT_SIGNAL_COLUMNS) <= set(others):
        table = {"columns": list(DEFAULT_SIGNAL_COLUMNS)}
    else:
        notes.cannot("signals.columns", f"the columns {', '.join(others)} are not the eight "
                     f"movements ({', '.join(DEFAULT_SIGNAL_COLUMNS)}): map each to a movement "
                     "in [signals] columns (same order as movements)")
        if len(others) == len(DEFAULT_SIGNAL_COLUMNS):
            table = {"columns": others}
    unknown = [c for c in codes if c not in STATE_WORDS]
    if unknown:
        notes.cannot("signals.states", f"state codes {', '.join(unknown)} have no known meaning: "
                     "map each to r, y or g in [signals] states")
    elif any(c not in ("r", "y", "g") for c in codes):
        table["states"] = {c: STATE_WORDS[c] for c in codes}
    return table


# ---- kind -----------------------------------------------------------------------------------
def classify_kind(tracks: pd.DataFrame, polygons: list[np.ndarray] | None = None
                  ) -> tuple[str | None, dict]:
    """``"freeway"``, ``"intersection"``, ``"roundabout"`` or None (undecided), and the figures.

    Per vehicle that travels >= :data:`MIN_TRAVEL_M` (rows faster than :data:`MOVING_MS`,
    positions smoothed over :data:`SMOOTH_S`, one row per :data:`SAMPLE_S`), the path
    resampled every :data:`STEP_M` metres gives the total turning T (the sum of |direction
    changes|). At least 25 % of vehicles above :data:`CIRCLE_DEG`: roundabout. One travel axis
    (doubled-angle resultant >= 0.8) with < 10 % of vehicles turning (T >= :data:`TURN_DEG`):
    freeway. At least 5 % turning, or two crossing axes (quadrupled-angle resultant >= 0.5):
    intersection. The lane polygons' axes (with a lane file) are reported and break a tie.
    """
    totals, angles = [], []
    moving = tracks[tracks["speed"] > MOVING_MS]
    order = np.lexsort((moving["t"].to_numpy(), moving["track_id"].to_numpy()))
    ids = moving["track_id"].to_numpy()[order]
    t_all = moving["t"].to_numpy()[order]
    xy_all = np.c_[moving["x"].to_numpy()[order], moving["y"].to_numpy()[order]]
    bounds = np.r_[0, np.flatnonzero(ids[1:] != ids[:-1]) + 1, len(ids)]
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        t, xy = t_all[a:b], xy_all[a:b]
        theta = _path_directions(t, xy)
        if theta is None:
            continue
        angles.append(theta)
        totals.append(float(np.degrees(np.abs(np.diff(np.unwrap(theta))).sum())))
    if not totals:
        return None, {"reason": f"no vehicle travels {MIN_TRAVEL_M:g} m", "vehicles": 0}
    t = np.asarray(totals)
    a = np.concatenate(angles)
    r2 = float(abs(np.exp(2j * a).mean()))
    r4 = float(abs(np.exp(4j * a).mean()))
    ev: dict[str, Any] = {
        "vehicles": len(t),
        "straight_fraction": float((t < STRAIGHT_DEG).mean()),
        "turning_fraction": float(((t >= TURN_DEG) & (t <= CIRCLE_DEG)).mean()),
        "circling_fraction": float((t > CIRCLE_DEG).mean()),
        "one_axis_resultant": r2,
        "two_axes_resultant": r4,
        "total_turning_median_deg": float(np.median(t)),
    }
    lanes_r2 = _lane_axis_resultant(polygons) if polygons else None
    ev["lane_axis_resultant"] = lanes_r2
    turning = ev["turning_fraction"] + ev["circling_fraction"]
    if ev["circling_fraction"] >= 0.25:
        ev["reason"] = (f"{ev['circling_fraction']:.0%} of {len(t)} vehicles turn more than "
                        f"{CIRCLE_DEG:g} deg in total (circulating)")
        return "roundabout", ev
    if r2 >= 0.8 and turning < 0.1:
        ev["reason"] = (f"one travel axis (resultant {r2:.2f}) and {turning:.0%} of {len(t)} "
                        "vehicles turning")
        return "freeway", ev
    if ev["turning_fraction"] >= 0.05 or r4 >= 0.5:
        ev["reason"] = (f"{ev['turning_fraction']:.0%} of {len(t)} vehicles turn "
                        f"{TURN_DEG:g}-{CIRCLE_DEG:g} deg; crossing axes resultant {r4:.2f}")
        return "intersection", ev
    if lanes_r2 is not None:
        kind = "freeway" if lanes_r2 >= 0.8 else "intersection"
        ev["reason"] = f"the lane polygons' axes (resultant {lanes_r2:.2f}) decide"
        return kind, ev
    ev["reason"] = (f"axis resultants {r2:.2f} / {r4:.2f}, {turning:.0%} turning: no clear "
                    "pattern")
    return None, ev


def _path_directions(t: np.ndarray, xy: np.ndarray) -> np.ndarray | None:
    """Directions [rad] of one vehicle's path every STEP_M metres (positions smoothed over
    SMOOTH_S, one row per SAMPLE_S); None when it travels less than MIN_TRAVEL_M."""
    if len(t) < 2:
        return None
    window = max(1, int(round(SMOOTH_S / max(float(np.median(np.diff(t))), 1e-3))))
    if len(xy) > window > 1:  # centred moving mean: measurement noise / sqrt(window)
        kernel = np.ones(window) / window
        pad = window // 2
        padded = np.pad(xy, ((pad, window - 1 - pad), (0, 0)), mode="edge")
        xy = np.c_[np.convolve(padded[:, 0], kernel, "valid"),
                   np.convolve(padded[:, 1], kernel, "valid")]
    _, first = np.unique(np.floor(t / SAMPLE_S), return_index=True)
    pts = xy[np.sort(first)]  # one row per SAMPLE_S: no jitter sum
    if len(pts) < 2:
        return None
    s = np.r_[0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
    if s[-1] < MIN_TRAVEL_M:
        return None
    grid = np.arange(0, s[-1], STEP_M)
    px, py = np.interp(grid, s, pts[:, 0]), np.interp(grid, s, pts[:, 1])
    theta = np.arctan2(np.diff(py), np.diff(px))
    return theta if len(theta) >= 2 else None


def _lane_axis_resultant(polygons: list[np.ndarray]) -> float | None:
    """Doubled-angle resultant of the polygons' long axes, weighted by their length (1 = all
    parallel, as on a freeway)."""
    angles, weights = [], []
    for p in polygons:
        if len(p) < 3:
            continue
        c = p - p.mean(axis=0)
        w, v = np.linalg.eigh(c.T @ c)
        major = v[:, -1]
        angles.append(math.atan2(-major[1], major[0]))  # image Y down
        weights.append(math.sqrt(max(w[-1], 0.0)))
    if not angles:
        return None
    z = np.exp(2j * np.asarray(angles))
    return float(abs((z * np.asarray(weights)).sum() / np.sum(weights)))


# ---- the file -------------------------------------------------------------------------------
def scenario_tables(*, name: str, repo: str, kind: str, width: int, height: int, fps: float,
                    px_per_m: float, patterns: tuple[str, ...], recording: str, lanes: dict,
                    signal: dict, geo: dict, osm: str | None) -> dict:
    """The scenario's tables (as :func:`tomllib.loads` would give them)."""
    raw: dict[str, Any] = {
        "site": {"name": name, "paper_name": name, "repo_name": repo, "kind": kind,
                 "signalized": bool(signal and signal["report"].get("read")),
                 "description": f"made by citysim-twin site init from {repo}"},
        "data": {"folder_names": [repo], "trajectory_patterns": list(patterns),
                 "recording": recording},
        "frame": {"width_px": width, "height_px": height, "fps": fps},
        "scale": {"px_per_m": "fit from data", "estimate_px_per_m": px_per_m, "known": False},
        "lanes": dict(lanes),
        "georeference": dict(geo),
    }
    if signal:
        raw["data"]["signal_patterns"] = signal["patterns"] or list(SIGNAL_PATTERNS)
        if signal["table"]:
            raw["signals"] = signal["table"]
    build: dict[str, Any] = {}
    if osm:
        build["osm"] = osm
    if signal and signal["report"].get("read"):
        build["signal_log"] = signal["file"]
    if build:
        raw["build"] = build
    return raw


KEY_COMMENTS = {
    "site.name": "site name: output folders <out>/<name>/ and file names",
    "site.paper_name": "a display name (the CitySim paper's name for CitySim sites)",
    "site.repo_name": "the recording's folder name",
    "site.description": "free text",
    "site.signalized": "a signal log drives traffic lights",
    "data.folder_names": "names the recording's folder may have",
    "data.recording": "this site's recording (relative to this file): read when no --data is given",
    "data.signal_patterns": "signal log file names",
    "scale.px_per_m": "refitted from each recording's px and ft columns",
    "scale.known": "not a published value",
    "lanes.count": "number of polygons in the lane file",
    "lanes.source": "where the lane polygons come from",
    "georeference.anchor_px": "the pixel at origin_lat/origin_lon: the frame centre",
    "georeference.approximate": "false: fitted from the data's Lat/Lon; true: an estimate",
    "georeference.origin_lon": "longitude of the anchor pixel [deg]",
    "georeference.note": "where the numbers come from (shown by info)",
    "build.osm": "OSM extract (relative to this file): citysim-twin build uses it",
    "build.signal_log": "signal log (relative to this file): the traffic-light program",
    "signals.columns": "the CSV column of each movement",
    "signals.layout": "one column per movement, or one state-string column",
    "signals.string_column": "the column holding the 8-character state strings",
    "signals.states": "file code -> r / y / g",
}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (float, np.floating)):
        if not math.isfinite(v):
            raise ValueError(f"no TOML form for {v!r}")
        return repr(float(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{json.dumps(str(k))} = {_toml_value(x)}"
                                for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {v!r}")


def render_toml(raw: dict, notes: _Notes, *, name: str, folder: Path) -> str:
    """The scenario text: every key with a comment saying what it is or how it was decided."""
    lines = [f"# Scenario of site {name!r}, written by `citysim-twin site init` from",
             f"# {folder} . Every key says how it was decided; paths are relative to this file.",
             "# Keys: docs/scenario.md; worked examples: docs/sites.md."]
    if notes.undecided:
        lines.append("# NOT DECIDED from the data (check these):")
        lines += [f"#   [{u['key'].split('.')[0]}] {u['key'].split('.', 1)[-1]}: {u['why']}"
                  for u in notes.undecided]
    for section, table in raw.items():
        lines += ["", f"[{section}]"]
        for key, value in table.items():
            comment = notes.comments.get(f"{section}.{key}") or KEY_COMMENTS.get(
                f"{section}.{key}") or _default_comment(section, key)
            lines.append(f"{key} = {_toml_value(value)}  # {' '.join(comment.split())}")
    return "\n".join(lines) + "\n"


def _default_comment(section: str, key: str) -> str:
    return {"frame.height_px": "frame height [px]", "frame.width_px": "frame width [px]",
            "georeference.origin_lat": "latitude of the anchor pixel [deg]",
            "georeference.image_x_bearing_deg": "compass bearing of image +X [deg]",
            "site.kind": "intersection / freeway / roundabout",
            "lanes.file": "CitySim lane polygon file (relative to this file)",
            "data.trajectory_patterns": "trajectory file names",
            "scale.estimate_px_per_m": "pixels per metre [px/m]",
            "frame.fps": "frames per second"}.get(f"{section}.{key}", f"[{section}] {key}")


def _loads(text: str, path: Path) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:  # a bug: the writer must write valid TOML
        raise RuntimeError(f"{path}: site init wrote invalid TOML: {exc}") from exc


def georef_residual(scenario: Scenario, report) -> dict | None:
    """Distance [m] between the data's Lat/Lon and where the written georeference puts the same
    points (the reader's fit samples: site x, y and lon, lat)."""
    samples = [f.fit_sample for f in report.files if f.fit_sample is not None]
    if not samples:
        return None
    s = np.concatenate(samples)
    g = scenario.georef
    if report.ft_per_px:
        g = g.with_ft_per_px(report.ft_per_px)
    e0, n0 = g.site_to_local(s[:, 0], s[:, 1])
    e1, n1 = g.wgs84_to_local(s[:, 2], s[:, 3])
    d = np.hypot(e0 - e1, n0 - n1)
    return {"points": int(len(d)), "rms_m": float(np.sqrt(np.mean(d**2))),
            "max_m": float(d.max())}


