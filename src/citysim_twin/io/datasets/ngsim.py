"""NGSIM vehicle trajectories (FHWA; US-101, I-80, Lankershim Blvd, Peachtree St): one CSV with
``Vehicle_ID``, ``Frame_ID``, ``Global_Time`` [ms], ``Local_X``, ``Local_Y``, ``Global_X``,
``Global_Y``, ``v_Length``, ``v_Width``, ``v_Class``, ``v_Vel`` … (and ``Location`` in the
combined release).

Conventions as published: **feet** and ft/s, **10 Hz**; ``Local_X`` is the lateral position of
the vehicle's **front centre** from the section's left edge (to the right of the direction of
travel), ``Local_Y`` the longitudinal position of the front centre along travel; ``Global_X/Y``
the same point in the state-plane CRS of the location (US survey feet): US-101 and Lankershim
NAD83 / California zone 5 (EPSG:2229), I-80 California zone 3 (EPSG:2227), Peachtree NAD83 /
Georgia West (EPSG:2240). ``v_Class`` 1 motorcycle, 2 automobile, 3 truck. No heading column: the
heading comes from the motion (±0.5 s), the box centre is the front centre moved back half a
length. The local frame (x = Local_X, y = Local_Y in metres) is right-handed with y along travel;
its georeference is a similarity fitted from Local to Global (residual reported). The combined
release reuses vehicle ids across time periods: a track is split where its frames jump by more
than 1 s (new ids ``id + k·100000``); exact duplicate rows are dropped with a warning.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from citysim_twin.errors import DataValidationError, Problem, UserInputError, display_path
from citysim_twin.geo import fit_similarity
from citysim_twin.io.citysim.ranges import MAX_BOX_SIDE_M, MAX_SPEED_MS
from citysim_twin.io.datasets import checks
from citysim_twin.io.datasets.common import (
    DatasetRecording,
    LaneStrip,
    LocalGeoref,
    assemble,
    header_of,
    heading_from_motion,
    read_columns,
    wrap,
)
from citysim_twin.units import FT_TO_M

log = logging.getLogger(__name__)

US_FT_M = 1200.0 / 3937.0
"""Metres per US survey foot (the state-plane unit)."""
LOCATIONS: dict[str, str] = {
    "us-101": "EPSG:2229", "lankershim": "EPSG:2229", "i-80": "EPSG:2227",
    "peachtree": "EPSG:2240",
}
"""NGSIM location → state-plane CRS of its Global_X/Global_Y."""
KINDS = {"us-101": "freeway", "i-80": "freeway", "lankershim": "intersection",
         "peachtree": "intersection"}
CLASSES = {1: "motorcycle", 2: "car", 3: "truck"}
FPS = 10.0
COLUMNS = {"Vehicle_ID": "int64", "Frame_ID": "int64", "Local_X": "float64", "Local_Y": "float64",
           "v_Length": "float64", "v_Width": "float64", "v_Class": "int64", "v_Vel": "float64"}
OPTIONAL = {"Global_X": "float64", "Global_Y": "float64", "Global_Time": "int64",
            "Location": "string", "Lane_ID": "float64"}
BOUNDS: dict[str, checks.Bound] = {
    **dict.fromkeys(("Vehicle_ID", "Frame_ID", "Global_Time"), checks.COUNTER),
    **dict.fromkeys(("Local_X", "Local_Y", "Global_X", "Global_Y"), checks.position(FT_TO_M)),
    **dict.fromkeys(("v_Length", "v_Width"), checks.Bound(-math.inf, MAX_BOX_SIDE_M / FT_TO_M,
                                                          "ft", missing_ok=True)),
    "v_Vel": checks.Bound(-MAX_SPEED_MS / FT_TO_M, MAX_SPEED_MS / FT_TO_M, "ft/s"),
}
"""The :mod:`.checks` bound of each column (feet and ft/s as published)."""
LANE_STRIP_KINDS = ("freeway",)
"""Site kinds whose lanes are taken from ``Lane_ID`` as straight bands along Local_Y."""
SPLIT_STRIDE = 100_000
HEADING_LAG = 5  # samples each side (0.5 s at 10 Hz)


TEXT_COLUMNS = ("Vehicle_ID", "Frame_ID", "Total_Frames", "Global_Time", "Local_X", "Local_Y",
                "Global_X", "Global_Y", "v_Length", "v_Width", "v_Class", "v_Vel", "v_Acc",
                "Lane_ID")
"""The first 14 columns of the original per-site text files (``trajectories-0750am-0805am.txt``
…): whitespace separated, no header; 18 columns on the freeways (then preceding, following,
spacing, headway), 24 on the arterials (then origin/destination zone, intersection, section,
direction, movement, preceding, following, spacing, headway)."""
TEXT_WIDTHS = (18, 24)


def _first_line(path: Path) -> str:
    try:
        with open(path, "rb") as fh:
            return fh.readline(1 << 16).decode("utf-8-sig", errors="replace")
    except OSError:
        return ""


def is_text_export(path: Path) -> bool:
    """True for an original NGSIM text file: a first line of 18 or 24 numbers, no header."""
    cells = _first_line(path).split()
    if len(cells) not in TEXT_WIDTHS:
        return False
    try:
        [float(v) for v in cells]
    except ValueError:
        return False
    return True


def read_text_export(path: Path) -> dict[str, np.ndarray]:
    """The :data:`TEXT_COLUMNS` of an original NGSIM text file (C parser, whitespace runs)."""
    source = display_path(path)
    width = len(_first_line(path).split())
    try:
        df = pd.read_csv(path, sep=r"\s+", header=None, usecols=range(len(TEXT_COLUMNS)),
                         names=list(TEXT_COLUMNS) + [f"c{k}" for k in range(len(TEXT_COLUMNS),
                                                                              width)],
                         dtype=np.float64, engine="c")
    except (ValueError, pd.errors.ParserError) as exc:
        raise DataValidationError([Problem(source, f"unreadable NGSIM text row: {exc}")]
                                  ) from None
    out = {k: df[k].to_numpy() for k in TEXT_COLUMNS}
    out["arterial"] = np.array(width == TEXT_WIDTHS[1])
    for k in ("Vehicle_ID", "Frame_ID", "Global_Time", "v_Class"):
        v = out[k]
        if not np.isfinite(v).all():
            row = int(np.flatnonzero(~np.isfinite(v))[0]) + 1
            raise DataValidationError([Problem(source, f"{k} missing", row=row, column=k)])
        out[k] = v.astype(np.int64)
    return out


def _has_intersections(path: Path) -> bool:
    """Whether a CSV's ``Int_ID`` column (read only when the location is otherwise unknown)
    names an intersection: the arterials' files do, the freeways' leave it empty or 0."""
    if "int_id" not in {h.lower() for h in header_of(path)}:
        return False
    ints = read_columns(path, {"Int_ID": "float64"}, fold_case=True)["Int_ID"]
    return bool(np.nanmax(np.r_[ints, 0.0]) > 0)


def location_from(text: str) -> str | None:
    """The NGSIM location named in a file/folder name or a ``Location`` value."""
    t = text.lower().replace("_", "-").replace(" ", "-")
    for key, names in (("us-101", ("us-101", "us101")), ("i-80", ("i-80", "i80")),
                       ("lankershim", ("lankershim",)), ("peachtree", ("peachtree",))):
        if any(n in t for n in names):
            return key
    return None


def location_from_global(gx: float, arterial: bool = False) -> str | None:
    """The state plane's easting range tells California zone 5 / zone 3 / Georgia West; in zone
    5, an ``arterial`` (intersection ids, or the arterials' 24-column text) is Lankershim."""
    if gx > 6.3e6:
        return "lankershim" if arterial else "us-101"
    if gx > 5.5e6:
        return "i-80"
    if 1.5e6 < gx < 3.5e6:
        return "peachtree"
    return None


def read_ngsim(path: Path, *, location: str | None = None) -> DatasetRecording:
    """One NGSIM CSV (or the only ``*.csv`` of a folder) → :class:`DatasetRecording`; with
    several locations in the file, ``location`` (else the one with most rows)."""
    path = Path(path)
    if path.is_dir():
        found = [p for p in sorted(path.glob("*.csv")) if not p.name.startswith("._")]
        if not found:
            found = [p for p in sorted(path.glob("*.txt")) if is_text_export(p)]
        if len(found) != 1:
            raise UserInputError(f"{display_path(path)}: expected one NGSIM .csv (or original "
                                 f".txt) file, found {len(found)}; give the file")
        path = found[0]
    source = display_path(path)
    c: dict[str, Any] = (
        read_text_export(path) if is_text_export(path) else
        read_columns(path, COLUMNS, optional=OPTIONAL, what="NGSIM trajectory", fold_case=True))
    checks.check_columns(source, c, BOUNDS, positions=("Local_X", "Local_Y"), scale_m=FT_TO_M)
    problems: list[str] = []
    if "Location" in c:
        locs = c.pop("Location")
        counts = pd.Series(np.asarray(locs.codes)).value_counts()
        counts = counts[counts.index >= 0]
        names = [str(locs.categories[i]).lower() for i in counts.index]
        want = location or (names[0] if names else None)
        if len(names) > 1:
            problems.append(f"{source}: {len(names)} locations in the file "
                            f"({', '.join(sorted(names))}); read {want}")
            lower = [str(v).lower() for v in locs.categories]
            keep = np.asarray(locs.codes) == (lower.index(want) if want in lower else -2)
            c = {k: a[keep] for k, a in c.items()}
        if location is not None and location.lower() not in names:
            raise UserInputError(f"{source}: no Location {location!r} in the file (have "
                                 f"{', '.join(sorted(names))})")
        loc = location_from(want or "") or location
    else:
        # the release's folders: US-101-LosAngeles-CA/vehicle-trajectory-data/0750am-0805am/
        loc = location or next((hit for p in [path, *path.parents][:5]
                                if (hit := location_from(p.name)) is not None), None)
        if loc is None and "Global_X" in c and len(c["Global_X"]):
            arterial = bool(c.pop("arterial", False)) or _has_intersections(path)
            loc = location_from_global(float(np.nanmedian(c["Global_X"])), arterial)
    c.pop("arterial", None)
    n_in = len(c["Vehicle_ID"])
    # the clock: Global_Time (ms) when present (Frame_ID restarts per period), else Frame_ID
    if "Global_Time" in c:
        gt = c["Global_Time"]
        frame = np.rint((gt - gt.min()) / 100.0).astype(np.int64) if n_in else gt
    else:
        frame = c["Frame_ID"] - (c["Frame_ID"].min() if n_in else 0)
    vid = c["Vehicle_ID"]
    if len(vid) > 1 and not np.all((vid[1:] > vid[:-1]) | ((vid[1:] == vid[:-1])
                                                           & (frame[1:] >= frame[:-1]))):
        order = np.lexsort((frame, vid))
        c = {k: a[order] for k, a in c.items()}
        vid, frame = vid[order], frame[order]
    same = np.r_[False, (vid[1:] == vid[:-1]) & (frame[1:] == frame[:-1])]
    if same.any():
        problems.append(f"{source}: {int(same.sum())} duplicate (Vehicle_ID, time) rows dropped")
        keep = ~same
        c = {k: a[keep] for k, a in c.items()}
        vid, frame = vid[keep], frame[keep]
    jump = np.r_[False, (vid[1:] == vid[:-1]) & (frame[1:] - frame[:-1] > FPS)]
    piece = np.cumsum(jump)
    piece -= np.maximum.accumulate(np.where(np.r_[True, vid[1:] != vid[:-1]], piece, 0))
    if jump.any():
        problems.append(f"{source}: {int(jump.sum())} vehicle id(s) reused after a gap > 1 s "
                        f"(split into new ids + k*{SPLIT_STRIDE})")
    car = vid + piece * SPLIT_STRIDE
    if jump.any():
        order = np.lexsort((frame, car))
        c = {k: a[order] for k, a in c.items()}
        car, frame = car[order], frame[order]
    fx, fy = c["Local_X"] * FT_TO_M, c["Local_Y"] * FT_TO_M
    length = c["v_Length"] * FT_TO_M
    width = c["v_Width"] * FT_TO_M
    bad = ~((length > 0) & (width > 0) & np.isfinite(fx) & np.isfinite(fy))
    if bad.any():
        row = int(np.flatnonzero(bad)[0]) + 1
        raise DataValidationError([Problem(source, f"{int(bad.sum())} row(s) with a missing or "
                                           "non-positive v_Length/v_Width or Local_X/Y",
                                           row=row)])
    heading = heading_from_motion(car, fx, fy, lag=HEADING_LAG, min_step_m=0.3)
    heading = np.where(np.isnan(heading), math.pi / 2, heading)  # never moved: along +y
    x = fx - 0.5 * length * np.cos(heading)
    y = fy - 0.5 * length * np.sin(heading)
    names = ["motorcycle", "car", "truck"]
    codes = np.ones(len(car), np.int64)  # unknown v_Class: car
    for k, name in CLASSES.items():
        codes[c["v_Class"] == k] = names.index(name)
    vclass = pd.Categorical.from_codes(codes, categories=names)
    tracks = assemble(frame=frame, car_id=car, x=x, y=y, heading=wrap(heading),
                      speed=c["v_Vel"] * FT_TO_M, length=length, width=width, vclass=vclass,
                      fps=FPS, source=source)
    rec = DatasetRecording("ngsim", f"ngsim_{(loc or 'site').replace('-', '')}", tracks, FPS,
                           [path], n_in, kind=KINDS.get(loc or "", "freeway"), problems=problems)
    rec.meta = {"location": loc}
    if "Lane_ID" in c and rec.kind in LANE_STRIP_KINDS:
        rec.lane_strips = lane_strips_from_ids(x, y, c["Lane_ID"])
    if loc in LOCATIONS and "Global_X" in c and "Global_Y" in c:
        rec.georef = fit_state_plane(fx, fy, c["Global_X"], c["Global_Y"], LOCATIONS[loc])
    elif loc is None:
        problems.append(f"{source}: location unknown (no Location column, name or state-plane "
                        "range): no georeference")
    return rec


def fit_state_plane(x_m: np.ndarray, y_m: np.ndarray, gx: np.ndarray, gy: np.ndarray,
                    crs: str, sample: int = 5000) -> LocalGeoref:
    """Similarity local metres → state plane (US ft) fitted on up to ``sample`` rows."""
    ok = np.isfinite(gx) & np.isfinite(gy)
    idx = np.flatnonzero(ok)
    if len(idx) > sample:
        idx = idx[np.linspace(0, len(idx) - 1, sample).astype(int)]
    src = np.column_stack([x_m[idx] / US_FT_M, y_m[idx] / US_FT_M])
    dst = np.column_stack([gx[idx], gy[idx]])
    scale, rot, (tx, ty) = fit_similarity(src, dst)
    c, s = math.cos(rot), math.sin(rot)
    pred = scale * (src @ np.array([[c, s], [-s, c]])) + np.array([tx, ty])
    rms = float(np.sqrt(np.mean(np.sum((pred - dst) ** 2, axis=1)))) * US_FT_M if len(idx) else None
    if abs(scale - 1.0) > 0.01:
        log.warning("NGSIM Local→Global fit has scale %.4f (expected 1)", scale)
    return LocalGeoref(crs, (float(tx), float(ty)), rotation_rad=float(rot), unit_m=US_FT_M,
                       source=f"similarity fitted Local_X/Y → Global_X/Y ({crs}); scale "
                       f"{scale:.5f}", rms_m=rms)


def lane_strips_from_ids(x: np.ndarray, y: np.ndarray, lane: np.ndarray,
                         min_rows: int = 50) -> list[LaneStrip]:
    """Straight lane bands along +y from NGSIM's ``Lane_ID`` (1 = leftmost): each lane's lateral
    centre is the median x of its rows, its edges halfway to the neighbours' (the outer edges
    mirror the inner ones), its extent along y the 0.5–99.5 % range of its rows. Lanes with
    fewer than ``min_rows`` rows are left out (ramps, rare ids)."""
    ids = [int(v) for v in np.unique(lane[np.isfinite(lane)]) if v >= 1]
    centres, spans = [], []
    for k in ids:
        m = lane == k
        if m.sum() < min_rows:
            continue
        centres.append(float(np.median(x[m])))
        spans.append((float(np.percentile(y[m], 0.5)), float(np.percentile(y[m], 99.5))))
    if not centres:
        return []
    order = np.argsort(centres)
    c = np.array(centres)[order]
    spans = [spans[i] for i in order]
    if len(c) == 1:
        edges = np.array([c[0] - 1.85, c[0] + 1.85])
    else:
        mids = 0.5 * (c[1:] + c[:-1])
        edges = np.r_[c[0] - (mids[0] - c[0]), mids, c[-1] + (c[-1] - mids[-1])]
    return [LaneStrip(float(edges[i]), float(edges[i + 1]), spans[i][0], spans[i][1], +1)
            for i in range(len(c))]
