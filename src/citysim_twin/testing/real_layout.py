"""Test helper: SYNTHETIC CitySim folders laid out as the real release is, written from the
format's public description (``shared/docs/citysim_format.md``), not by the package's writer.

The vehicles are :func:`citysim_twin.testing.polygon_tracks.generate`'s kinematic tracks on the
site's real lane polygons (SYNTHETIC). Everything a reader meets in a real folder is written
here by its own arithmetic:

* ``<Site folder>/Trajectories/<Name>-01.csv`` … ``-NN.csv``, one file per consecutive
  segment of one run of vehicles (a vehicle crossing a boundary is in both files), each file's
  ``carId`` counting from 1 again (ids are unique within a file only) and ``frameNum``
  restarting at 0 (``frames="restart"``) or running on (``frames="continuous"``);
* the older release's names (``University@Alafaya-01.csv``) with the aliases ``carID``,
  ``frameNUM``, ``laneNumber``; macOS ``._*`` forks, ``*_located.csv`` and ``metadata.csv``
  beside the trajectories;
* pixel columns at the scenario frame; feet = pixel × k with a true scale that is not the
  scenario's estimate (``px_per_m``); Lat/Lon from a true georeference (equirectangular about
  an origin a few metres off the scenario's, image +X at ``bearing_deg``); speed [mph];
  ``heading`` compass degrees; ``course`` from image +X towards image +Y;
* laneIds by the official rule on the bundled polygons (``lane_ids="official"``) or a release
  labelling with 36 ids (``"release36"``: channels 35–38 one id, junction regions −1);
* a few empty cells, rows in frame-major order with some rows swapped;
* a signal timing log per segment (``startFrame``, ``eventDuration`` [s], the eight movement
  columns holding ``r``/``y``/``g``, one row per change; ``startFrame`` on the segment's clock);
* ``hong_kong=True``: no feet, speed or heading columns at all (pixels, course, laneId only);
  ``course=False``: no ``course`` column either.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.io.lanes import lane_id_at, site_lane_polygons
from citysim_twin.scenario import Scenario, load_scenario
from citysim_twin.testing.polygon_tracks import generate

FT_PER_M = 1.0 / 0.3048
MPH_PER_MS = 1.0 / 0.44704
WGS84_A_M, WGS84_F = 6_378_137.0, 1.0 / 298.257223563
"""WGS84 ellipsoid: semi-major axis [m], flattening."""
POINTS = ("carCenter", "head", "tail", "boundingBox1", "boundingBox2", "boundingBox3",
          "boundingBox4")
MOVEMENTS = ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT")
PHASES: tuple[tuple[tuple[str, ...], float], ...] = (
    (("NBL", "SBL"), 8.0), (("NBT", "SBT"), 14.0), (("EBL", "WBL"), 7.0), (("EBT", "WBT"), 12.0))
"""A fixed-time plan: (movements green together, green [s]); 3 s yellow, 1 s all-red after each."""
YELLOW_S, ALL_RED_S = 3.0, 1.0


@dataclass
class RealFolder:
    """What :func:`write_real_folder` wrote: the site folder, its trajectory and signal files,
    and the truth of each segment (canonical tracks, site metres of the *true* scale)."""

    root: Path
    trajectory_files: list[Path] = field(default_factory=list)
    signal_files: list[Path] = field(default_factory=list)
    decoys: list[Path] = field(default_factory=list)
    truth: list[pd.DataFrame] = field(default_factory=list)
    first_frames: list[int] = field(default_factory=list)
    empty_cells: list[tuple[str, int, str]] = field(default_factory=list)
    """(file name, 1-based data row, column) of every cell left empty."""


def _pixels(scenario: Scenario, tracks: pd.DataFrame) -> dict[str, np.ndarray]:
    """The 7 box points [px] of each row (corners 1 FR, 2 RR, 3 RL, 4 FL), from the pose."""
    x, y = tracks["x"].to_numpy(), tracks["y"].to_numpy()
    h = tracks["heading"].to_numpy()
    half_l, half_w = tracks["length"].to_numpy() / 2, tracks["width"].to_numpy() / 2
    ux, uy = np.cos(h), np.sin(h)  # forward, site frame (right-handed)
    lx, ly = -uy, ux  # left
    offsets = {
        "carCenter": (0.0, 0.0), "head": (1.0, 0.0), "tail": (-1.0, 0.0),
        "boundingBox1": (1.0, -1.0), "boundingBox2": (-1.0, -1.0),
        "boundingBox3": (-1.0, 1.0), "boundingBox4": (1.0, 1.0),
    }
    out = {}
    for name, (f, s) in offsets.items():
        px, py = scenario.georef.site_to_px(x + f * half_l * ux + s * half_w * lx,
                                            y + f * half_l * uy + s * half_w * ly)
        out[f"{name}X"], out[f"{name}Y"] = np.asarray(px), np.asarray(py)
    return out


def _latlon(px: np.ndarray, py: np.ndarray, *, anchor_px: tuple[float, float], px_per_m: float,
            origin: tuple[float, float], bearing_deg: float) -> tuple[np.ndarray, np.ndarray]:
    """(lat, lon) [deg] of pixels: image +X at compass ``bearing_deg``, image +Y 90° clockwise;
    a local tangent plane on the ellipsoid's radii of curvature at ``origin`` (mm over 300 m)."""
    dx, dy = (px - anchor_px[0]) / px_per_m, (py - anchor_px[1]) / px_per_m  # image axes [m]
    b = math.radians(bearing_deg)
    north = dx * math.cos(b) - dy * math.sin(b)
    east = dx * math.sin(b) + dy * math.cos(b)
    lat0, lon0 = origin
    e2 = WGS84_F * (2.0 - WGS84_F)
    w = 1.0 - e2 * math.sin(math.radians(lat0)) ** 2
    meridian, normal = WGS84_A_M * (1.0 - e2) / w**1.5, WGS84_A_M / math.sqrt(w)  # radii [m]
    lat = lat0 + np.degrees(north / meridian)
    lon = lon0 + np.degrees(east / (normal * math.cos(math.radians(lat0))))
    return lat, lon


def _release36(official: np.ndarray) -> np.ndarray:
    """A release labelling with 36 ids: approaches 0–34 kept, channels 35–38 → 35, junction −1."""
    out = official.copy()
    out[(official >= 35) & (official <= 38)] = 35
    out[official >= 39] = -1
    return out


def _table(scenario: Scenario, tracks: pd.DataFrame, *, ft_per_px: float, first_frame: int,
           latlon: dict | None, lane_ids: str, hong_kong: bool, with_course: bool = True
           ) -> dict[str, np.ndarray]:
    """The CitySim columns (official names) of one segment's tracks, frame-major order."""
    tracks = tracks.sort_values(["frame", "car_id"], kind="stable").reset_index(drop=True)
    pts = _pixels(scenario, tracks)
    cols: dict[str, np.ndarray] = {
        "frameNum": tracks["frame"].to_numpy() + first_frame,
        "carId": tracks["car_id"].to_numpy(),
        **pts,
    }
    if not hong_kong:
        cols |= {f"{k}ft": v * ft_per_px for k, v in pts.items()}
    if latlon is not None:
        for p in POINTS:
            lat, lon = _latlon(pts[f"{p}X"], pts[f"{p}Y"], **latlon)
            cols[f"{p}Lat"], cols[f"{p}Lon"] = lat, lon
    h = tracks["heading"].to_numpy()
    course = np.degrees(-h) % 360.0  # image Y points down: clockwise on screen
    if not hong_kong:
        cols["speed"] = tracks["speed"].to_numpy() * MPH_PER_MS
        bearing = latlon["bearing_deg"] if latlon else 0.0
        cols["heading"] = (bearing + course) % 360.0
    if with_course:
        cols["course"] = course
    polys = site_lane_polygons(scenario)
    official = lane_id_at(polys, pts["carCenterX"], pts["carCenterY"])
    cols["laneId"] = _release36(official) if lane_ids == "release36" else official
    return cols


def _signal_rows(seconds: float, first_frame: int, fps: float, offset_s: float
                 ) -> list[list[object]]:
    """One row per change of any signal over ``seconds`` (the plan started ``offset_s`` before
    the segment's first frame; the first and last event cut at the segment's ends):
    startFrame, eventDuration [s], eight states."""
    events: list[tuple[float, float, dict[str, str]]] = []
    t = -offset_s
    while t < seconds:
        for greens, g in PHASES:
            for dur, state in ((g, "g"), (YELLOW_S, "y"), (ALL_RED_S, None)):
                states = {m: (state if state and m in greens else "r") for m in MOVEMENTS}
                events.append((t, dur, states))
                t += dur
    rows = []
    for start, dur, states in events:
        end = start + dur
        if end <= 0 or start >= seconds:
            continue
        s, e = max(start, 0.0), min(end, seconds)  # the log covers the video, no more
        rows.append([first_frame + int(round(s * fps)), round(e - s, 3),
                     *(states[m] for m in MOVEMENTS)])
    return rows


def _write_csv(path: Path, header: list[str], cols: dict[str, np.ndarray], order: list[str],
               empty: set[tuple[int, str]]) -> None:
    """``cols`` (official names ``order``, written as ``header``) row by row; ``empty``:
    (0-based row, official column) cells left blank; 4 decimals (Lat/Lon 8)."""
    n = len(cols[order[0]])
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        for i in range(n):
            row = []
            for c in order:
                v = cols[c][i]
                if (i, c) in empty:
                    row.append("")
                elif c in ("frameNum", "carId", "laneId"):
                    row.append(str(int(v)))
                elif c.endswith(("Lat", "Lon")):
                    row.append(f"{v:.8f}")
                else:
                    row.append(f"{v:.4f}")
            w.writerow(row)


def write_real_folder(
    root: str | Path,
    site: str = "intersection_a",
    *,
    segments: int = 3,
    seconds: float = 6.0,
    seed: int = 0,
    naming: str = "release",
    frames: str = "restart",
    px_per_m: float | None = None,
    lane_ids: str = "official",
    latlon: bool = True,
    hong_kong: bool = False,
    course: bool = True,
    empty_cells: int = 3,
    swapped_rows: int = 4,
    signals: bool = True,
    decoys: bool = True,
) -> RealFolder:
    """A SYNTHETIC CitySim site folder ``root/<Site folder>/`` as the real release lays it out
    (see the module docstring). ``naming``: ``"release"`` (``IntersectionA-01.csv``, official
    column names) or ``"older"`` (``University@Alafaya-01.csv``, the aliases); ``seconds`` per
    segment; ``px_per_m`` the true scale (default 1.5 % off the scenario's estimate)."""
    scenario = load_scenario(site)
    rng = np.random.default_rng(seed)
    fps = float(scenario.fps)
    est = scenario.georef.px_per_m
    true_px_per_m = px_per_m if px_per_m is not None else est * 0.985
    ft_per_px = FT_PER_M / true_px_per_m
    repo = scenario.section("site").get("repo_name", scenario.name)
    paper = scenario.section("site").get("paper_name", scenario.name).replace(" ", "")
    name = repo if naming == "older" else paper
    folder = Path(root) / repo
    traj = folder / "Trajectories"
    traj.mkdir(parents=True, exist_ok=True)
    out = RealFolder(folder)
    geo = scenario.section("georeference")
    ll = None
    if latlon and not hong_kong:
        ll = {"anchor_px": tuple(geo.get("anchor_px", (0.0, 0.0))), "px_per_m": true_px_per_m,
              "origin": (geo["origin_lat"] + 3e-5, geo["origin_lon"] - 2e-5),
              "bearing_deg": float(geo.get("image_x_bearing_deg", 0.0)) + 1.5}
    aliases = {"carId": "carID", "frameNum": "frameNUM", "laneId": "laneNumber"}
    n_frames = int(round(seconds * fps))
    every = generate(scenario, minutes=segments * seconds / 60.0, seed=seed)
    for seg in range(segments):  # consecutive video segments: a vehicle may be in two files
        tracks = every[(every["frame"] >= seg * n_frames)
                       & (every["frame"] < (seg + 1) * n_frames)].copy()
        tracks["frame"] -= seg * n_frames
        ids = np.unique(tracks["car_id"].to_numpy())  # carId counts from 1 in every file
        tracks["car_id"] = np.searchsorted(ids, tracks["car_id"].to_numpy()) + 1
        first = 0 if frames == "restart" else seg * n_frames
        cols = _table(scenario, tracks, ft_per_px=ft_per_px, first_frame=first, latlon=ll,
                      lane_ids=lane_ids, hong_kong=hong_kong, with_course=course)
        cols = {c: np.array(v) for c, v in cols.items()}  # writable copies
        order = list(cols)
        n = len(cols["frameNum"])
        for _ in range(swapped_rows):  # a few rows out of order
            i, j = (int(v) for v in rng.integers(0, n, 2))
            for c in order:
                cols[c][[i, j]] = cols[c][[j, i]]
        blank_cols: list[str] = [c for c in ("speed", "carCenterLat", "headXft", "course")
                                 if c in cols]
        empty: set[tuple[int, str]] = set()
        if blank_cols:
            empty = {(int(rng.integers(1, n - 1)), blank_cols[k % len(blank_cols)])
                     for k in range(empty_cells)}
        header = [aliases.get(c, c) if naming == "older" else c for c in order]
        path = traj / f"{name}-{seg + 1:02d}.csv"
        _write_csv(path, header, cols, order, empty)
        out.empty_cells += [(path.name, i + 1, c) for i, c in sorted(empty)]
        out.trajectory_files.append(path)
        out.first_frames.append(first)
        truth = tracks.copy()
        truth[["x", "y", "speed"]] *= est / true_px_per_m  # site metres of the true scale
        truth["frame"] += first
        truth["t"] = truth["frame"] / fps
        out.truth.append(truth.reset_index(drop=True))
        if signals and scenario.signalized:
            sig = folder / "Signals" / f"{name}-{seg + 1:02d}-signal.csv"
            sig.parent.mkdir(exist_ok=True)
            rows = _signal_rows(seconds, first, fps, offset_s=float(rng.uniform(0.0, 40.0)))
            with open(sig, "w", newline="", encoding="utf-8") as fh:
                w = csv.writer(fh)
                w.writerow(["startFrame", "eventDuration", *MOVEMENTS])
                w.writerows(rows)
            out.signal_files.append(sig)
    if decoys:
        first_file = out.trajectory_files[0]
        fork = traj / f"._{first_file.name}"
        fork.write_bytes(b"\x00\x05\x16\x07\x00\x02\x00\x00Mac OS X        " + bytes(64))
        located = traj / f"{first_file.stem}_located.csv"
        located.write_text("carId,frameNum,lat,lon\n1,0,28.5,-81.2\n", encoding="utf-8")
        meta = traj / "metadata.csv"
        meta.write_text("file,fps,frames\n" + "".join(
            f"{p.name},30,{n_frames}\n" for p in out.trajectory_files), encoding="utf-8")
        out.decoys = [fork, located, meta]
        if out.signal_files:
            sfork = out.signal_files[0].parent / f"._{out.signal_files[0].name}"
            sfork.write_bytes(bytes(82))
            out.decoys.append(sfork)
    return out
