"""SYNTHETIC CitySim-format recordings of places the package does not ship, written from the
format's public description (UCF-SST CitySim wiki) without the package's own writer or
georeference, for the tests of ``site init``, ``info`` and the all-sites checks.

Vehicles follow smoothed polylines (intersection movements, freeway lanes with lane changes,
roundabout circulation) in an image-aligned metric frame ``u`` (= image +X) and ``w`` (= image
−Y, so u, w is right-handed). Columns: pixels ``X = (u + W/2)·ppm``, ``Y = (H/2 − w)·ppm`` (u, w from the frame centre); feet = pixels ×
``k`` (k = 1 / (ppm · 0.3048), no offset, no flip); Lat/Lon from the local east/north offset of
each point from the frame centre on the WGS84 ellipsoid (meridian and prime-vertical radii at
the origin: second-order accurate, ≈ mm over the frame); ``speed`` mph; ``course`` degrees from
image +X towards image +Y; ``heading`` compass degrees; box corners 1 front-right, 2 rear-right,
3 rear-left, 4 front-left. Measurement noise on the box centre, heading and speed.

Odd cases (``odd=True``): one vehicle with a 12-frame gap, one row with a NaN speed, a parked
car (speed 0, jittering heading), a vehicle that appears mid-frame, a macOS ``._`` fork and a
``metadata.csv`` next to the trajectory files.
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

FT_PER_M = 1 / 0.3048
MPH_PER_MS = 1 / 0.44704
WGS84_A = 6378137.0
WGS84_E2 = 6.69437999014e-3
POINTS = ("carCenter", "head", "tail", "boundingBox1", "boundingBox2", "boundingBox3",
          "boundingBox4")
COLUMNS = (["frameNum", "carId"] + [f"{p}{a}" for p in POINTS for a in "XY"]
           + [f"{p}{a}ft" for p in POINTS for a in "XY"]
           + [f"{p}{a}" for p in POINTS for a in ("Lat", "Lon")]
           + ["speed", "heading", "course", "laneId"])

WEST_OAKLAND = (37.80765, -122.30042)
"""Centre of tests/data/osm/osmnx_West-Oakland.osm.bz2 (a place the package does not ship)."""


@dataclass(frozen=True)
class Place:
    """Where the synthetic drone frame is: centre, bearing of image +X, scale, frame size."""

    lat: float = WEST_OAKLAND[0]
    lon: float = WEST_OAKLAND[1]
    bearing_deg: float = 30.0
    px_per_m: float = 21.0
    frame: tuple[int, int] = (3840, 2160)
    fps: float = 30.0

    @property
    def half_m(self) -> tuple[float, float]:
        return self.frame[0] / 2 / self.px_per_m, self.frame[1] / 2 / self.px_per_m

    def latlon(self, u: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(lat, lon) [deg] of image-aligned metres (u, w) from the frame centre."""
        b = math.radians(self.bearing_deg)
        east = u * math.sin(b) - w * math.cos(b)
        north = u * math.cos(b) + w * math.sin(b)
        phi = math.radians(self.lat)
        s2 = math.sin(phi) ** 2
        meridian = WGS84_A * (1 - WGS84_E2) / (1 - WGS84_E2 * s2) ** 1.5
        prime = WGS84_A / math.sqrt(1 - WGS84_E2 * s2)
        return (self.lat + np.degrees(north / meridian),
                self.lon + np.degrees(east / (prime * math.cos(phi))))


def _right(d: np.ndarray) -> np.ndarray:
    """Right-hand normal of a direction in the right-handed (u, w) frame."""
    return np.array([d[1], -d[0]])


def _smooth(points: np.ndarray, step: float = 0.5, window_m: float = 8.0) -> np.ndarray:
    """Polyline resampled every ``step`` m and smoothed by a moving average (rounded corners)."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.r_[0, np.cumsum(seg)]
    grid = np.arange(0, s[-1], step)
    pts = np.c_[np.interp(grid, s, points[:, 0]), np.interp(grid, s, points[:, 1])]
    k = max(1, int(window_m / step))
    pad = np.r_[np.repeat(pts[:1], k, 0), pts, np.repeat(pts[-1:], k, 0)]
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    return np.c_[np.convolve(pad[:, 0], kernel, "valid"), np.convolve(pad[:, 1], kernel, "valid")]


def intersection_paths(place: Place, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Movements between four legs along the image axes (through, left, right; two lanes)."""
    hu, hw = place.half_m
    legs = [np.array(v, float) for v in ((1, 0), (0, 1), (-1, 0), (0, -1))]
    far = [hu - 4, hw - 4, hu - 4, hw - 4]
    out = []
    for _ in range(n):
        i = int(rng.integers(4))
        turn = rng.choice([0, 1, -1], p=[0.6, 0.2, 0.2])  # through, left, right
        j = (i + 2 + turn) % 4 if turn else (i + 2) % 4
        lane = 1.8 if turn != -1 and rng.random() < 0.5 else 5.4
        if turn == 1:
            lane = 1.8
        e_in, e_out = legs[i], legs[j]
        r_in, r_out = _right(-e_in), _right(e_out)
        p0, p1 = far[i] * e_in + lane * r_in, 14 * e_in + lane * r_in
        q1, q0 = 14 * e_out + lane * r_out, far[j] * e_out + lane * r_out
        if turn:
            # the corner where the approach line p1 − t·e_in meets the exit line q1 − s·e_out
            t = np.linalg.solve(np.c_[-e_in, e_out], q1 - p1)[0]
            corner = p1 - t * e_in
            pts = np.array([p0, p1, corner, q1, q0])
        else:
            pts = np.array([p0, p1, q1, q0])
        out.append(_smooth(pts))
    return out


def freeway_paths(place: Place, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Two carriageways of three lanes along an axis 8 deg off image +X; some lane changes."""
    hu, _ = place.half_m
    ang = math.radians(8.0)
    axis = np.array([math.cos(ang), math.sin(ang)])
    normal = _right(axis)
    reach = hu / math.cos(ang) - 6
    out = []
    for _ in range(n):
        sign = 1 if rng.random() < 0.5 else -1
        d = sign * axis
        lanes = [2.0 + 3.6 * k for k in range(3)]
        lane = lanes[int(rng.integers(3))]
        r = sign * normal
        start, end = -reach * d, reach * d
        if rng.random() < 0.3:  # a lane change over about 60 m in the middle
            lane2 = lanes[(lanes.index(lane) + 1) % 3]
            pts = np.array([start + lane * r, -30 * d + lane * r, 30 * d + lane2 * r,
                            end + lane2 * r])
        else:
            pts = np.array([start + lane * r, end + lane * r])
        out.append(_smooth(pts, window_m=2.0))
    return out


def roundabout_paths(place: Place, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """Four legs into a circle of radius 16 m, circulating counter-clockwise (right-hand)."""
    _, hw = place.half_m
    radius, delta = 16.0, math.radians(14.0)
    out = []
    for _ in range(n):
        i = int(rng.integers(4))
        k = int(rng.integers(1, 4))  # exit 1, 2 or 3 quarter turns on
        phi0 = i * math.pi / 2
        e_in = np.array([math.cos(phi0), math.sin(phi0)])
        r_in = _right(-e_in)
        phis = np.linspace(phi0 + delta, phi0 + k * math.pi / 2 - delta, 40)
        arc = np.c_[radius * np.cos(phis), radius * np.sin(phis)]
        phi1 = phi0 + k * math.pi / 2
        e_out = np.array([math.cos(phi1), math.sin(phi1)])
        r_out = _right(e_out)
        far = hw - 4
        pts = np.vstack([far * e_in + 2.0 * r_in, (radius + 10) * e_in + 2.0 * r_in, arc,
                         (radius + 10) * e_out + 2.0 * r_out, far * e_out + 2.0 * r_out])
        out.append(_smooth(pts, window_m=5.0))
    return out


PATHS = {"intersection": intersection_paths, "freeway": freeway_paths,
         "roundabout": roundabout_paths}


def _vehicle_rows(path: np.ndarray, speed: float, first_frame: int, fps: float,
                  curvy: bool) -> dict[str, np.ndarray]:
    """Rows at every frame of a vehicle driving ``path`` at ``speed`` [m/s] (55 % of it where
    the path turns, when ``curvy``)."""
    seg = np.hypot(*np.diff(path, axis=0).T)
    s = np.r_[0, np.cumsum(seg)]
    heading_path = np.unwrap(np.arctan2(np.gradient(path[:, 1]), np.gradient(path[:, 0])))
    turning = np.abs(np.interp(s + 3, s, heading_path) - heading_path) > 0.05
    v_path = np.where(curvy & turning, 0.55 * speed, speed)
    t_path = np.r_[0, np.cumsum(seg / v_path[:-1])]
    t = np.arange(0, t_path[-1], 1 / fps)
    dist = np.interp(t, t_path, s)
    u = np.interp(dist, s, path[:, 0])
    w = np.interp(dist, s, path[:, 1])
    th = np.interp(dist, s, heading_path)
    v = np.gradient(dist) * fps if len(dist) > 1 else np.full(len(dist), speed)
    return {"frame": first_frame + np.arange(len(t)), "u": u, "w": w, "th": th, "v": v}


def make_rows(kind: str, place: Place, *, vehicles: int = 40, seconds: float = 120.0,
              seed: int = 0, noise_m: float = 0.1, odd: bool = True) -> pd.DataFrame:
    """Per-row truth (frame, car, u, w [m], heading th [rad, CCW from +u], v [m/s], L, W)."""
    rng = np.random.default_rng(seed)
    paths = PATHS[kind](place, rng, vehicles)
    parts = []
    for car, path in enumerate(paths, start=1):
        first = int(rng.uniform(0, seconds * place.fps * 0.7))
        speed = rng.uniform(24, 30) if kind == "freeway" else rng.uniform(9, 14)
        rows = _vehicle_rows(path, speed, first, place.fps, kind != "freeway")
        length, width = rng.uniform(4.2, 5.4), rng.uniform(1.75, 2.05)
        if car % 13 == 0:
            length, width = rng.uniform(9.0, 12.0), 2.5  # a truck
        df = pd.DataFrame(rows)
        df["car"], df["L"], df["W"] = car, length, width
        df["u0"], df["w0"] = path[0]  # where the vehicle's path starts (its approach)
        if odd and car == 1:  # a vehicle that appears mid-frame: drop its first 40 %
            df = df.iloc[int(len(df) * 0.4):]
        if odd and car == 2 and len(df) > 60:  # a 12-frame gap
            df = df.drop(df.index[30:42])
        parts.append(df)
    if odd:  # a parked car near the frame edge for the whole recording
        n = int(seconds * place.fps * 0.5)
        hu, hw = place.half_m
        parts.append(pd.DataFrame({
            "frame": np.arange(n), "u": -hu + 10.0, "w": hw - 8.0,
            "th": 0.3 + rng.normal(0, 0.01, n), "v": 0.0, "car": len(paths) + 1,
            "L": 4.6, "W": 1.9}))
    truth = pd.concat(parts, ignore_index=True)
    truth["u_obs"] = truth["u"] + rng.normal(0, noise_m, len(truth))
    truth["w_obs"] = truth["w"] + rng.normal(0, noise_m, len(truth))
    truth["th_obs"] = truth["th"] + rng.normal(0, math.radians(0.5), len(truth))
    truth["v_obs"] = np.abs(truth["v"] + rng.normal(0, 0.05, len(truth)))
    return truth


def citysim_columns(truth: pd.DataFrame, place: Place, *, latlon: bool = True,
                    lane_id: np.ndarray | None = None) -> pd.DataFrame:
    """The CitySim columns of observed rows (pixels, feet, Lat/Lon, speed, heading, course)."""
    ppm, k = place.px_per_m, FT_PER_M / place.px_per_m
    hu, hw = place.half_m
    u, w, th = (truth[c].to_numpy() for c in ("u_obs", "w_obs", "th_obs"))
    d = np.c_[np.cos(th), np.sin(th)]
    r = np.c_[d[:, 1], -d[:, 0]]
    half_l, half_w = truth["L"].to_numpy()[:, None] / 2, truth["W"].to_numpy()[:, None] / 2
    c = np.c_[u, w]
    pts = {"carCenter": c, "head": c + half_l * d, "tail": c - half_l * d,
           "boundingBox1": c + half_l * d + half_w * r, "boundingBox2": c - half_l * d + half_w * r,
           "boundingBox3": c - half_l * d - half_w * r, "boundingBox4": c + half_l * d - half_w * r}
    out: dict[str, np.ndarray] = {"frameNum": truth["frame"].to_numpy(),
                                  "carId": truth["car"].to_numpy()}
    for name, p in pts.items():
        out[f"{name}X"] = np.round((p[:, 0] + hu) * ppm, 3)
        out[f"{name}Y"] = np.round((hw - p[:, 1]) * ppm, 3)
    for name in pts:
        out[f"{name}Xft"] = np.round(out[f"{name}X"] * k, 4)
        out[f"{name}Yft"] = np.round(out[f"{name}Y"] * k, 4)
    for name, p in pts.items():
        lat, lon = place.latlon(p[:, 0], p[:, 1])
        out[f"{name}Lat"], out[f"{name}Lon"] = np.round(lat, 9), np.round(lon, 9)
    course = np.mod(np.degrees(-th), 360.0)  # image +X towards image +Y (clockwise on screen)
    out["speed"] = np.round(truth["v_obs"].to_numpy() * MPH_PER_MS, 3)
    out["heading"] = np.round(np.mod(place.bearing_deg + course, 360.0), 3)
    out["course"] = np.round(course, 3)
    out["laneId"] = lane_id if lane_id is not None else np.full(len(truth), -1)
    df = pd.DataFrame(out)
    if not latlon:
        df = df[[c for c in df.columns if not c.endswith(("Lat", "Lon"))]]
    return df


def write_site_recording(root: str | Path, kind: str = "intersection", *, name: str = "OakSt",
                         place: Place | None = None, segments: int = 2, vehicles: int = 30,
                         seconds: float = 90.0, seed: int = 0, latlon: bool = True,
                         odd: bool = True, suffix: str = ".csv", noise_m: float = 0.1
                         ) -> tuple[Path, list[pd.DataFrame]]:
    """``root/Trajectories/<name>-NN<suffix>`` (frame-major rows, as CitySim files are) and the
    per-segment truth tables."""
    place = place or Place()
    root = Path(root)
    traj = root / "Trajectories"
    traj.mkdir(parents=True, exist_ok=True)
    truths = []
    for i in range(1, segments + 1):
        truth = make_rows(kind, place, vehicles=vehicles, seconds=seconds, seed=seed + i, odd=odd,
                          noise_m=noise_m)
        df = citysim_columns(truth, place, latlon=latlon)
        df = df.sort_values(["frameNum", "carId"], kind="stable").reset_index(drop=True)
        if odd and i == 1:
            df.loc[len(df) // 2, "speed"] = np.nan  # one NaN cell
        path = traj / f"{name}-{i:02d}{suffix}"
        if suffix == ".parquet":
            df.to_parquet(path, index=False)
        elif suffix.endswith(".gz"):
            path.write_bytes(gzip.compress(df.to_csv(index=False).encode(), compresslevel=1))
        else:
            df.to_csv(path, index=False)
        truths.append(truth)
    if odd:
        (traj / f"._{name}-01.csv").write_bytes(b"\x00\x05\x16\x07 macOS resource fork")
        (traj / "metadata.csv").write_text("site,minutes\nsomewhere,1\n")
    return root, truths


def write_signal_csv(path: str | Path, *, columns: tuple[str, ...] = ("SBL", "SBT", "WBL", "WBT",
                     "NBL", "NBT", "EBL", "EBT"), codes: tuple[str, str, str] = ("r", "y", "g"),
                     cycle_s: float = 60.0, seconds: float = 180.0, fps: float = 30.0) -> Path:
    """A CitySim interval signal log (startFrame, eventDuration, 8 movement columns): a two-phase
    plan, north-south green then east-west green, with 3 s yellows."""
    r, y, g = codes
    ns = [i for i, c in enumerate(columns) if i in (0, 1, 4, 5)]
    rows, t = [], 0.0
    half = cycle_s / 2
    while t < seconds:
        for phase in (0, 1):
            green = ns if phase == 0 else [i for i in range(len(columns)) if i not in ns]
            for state, dur in ((g, half - 3.0), (y, 3.0)):
                states = [state if i in green else r for i in range(len(columns))]
                rows.append([int(round(t * fps)), dur, *states])
                t += dur
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pd.DataFrame(rows, columns=["startFrame", "eventDuration", *columns]).to_csv(path, index=False)
    return path
