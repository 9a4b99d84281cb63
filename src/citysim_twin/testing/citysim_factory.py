"""Test helper (reusable by every part): small, valid CitySim trajectory files built from poses.

``make_tracks`` gives canonical tracks (site metres) of vehicles driving straight at constant
speed; ``citysim_frame`` turns them into the exact 48-column CitySim schema through the package's
CitySim writer (:func:`citysim_twin.io.citysim_writer.citysim_table`); ``write_recording``
lays files out like a real CitySim folder (``Trajectories/<Name>-NN.csv``). Synthetic test data.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin import tracks as tr
from citysim_twin.io.citysim_writer import citysim_table, write_citysim_csv
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.scenario import load_scenario


def make_tracks(
    site: str = "intersection_a",
    *,
    n_vehicles: int = 4,
    n_frames: int = 60,
    seed: int = 0,
    first_frame: int = 0,
) -> pd.DataFrame:
    """Canonical tracks of ``n_vehicles`` cars crossing the image centre on straight lines."""
    scenario = load_scenario(site)
    rng = np.random.default_rng(seed)
    w, h = scenario.frame_size_px
    cx, cy = scenario.georef.px_to_site(w / 2, h / 2)
    rows = []
    for car in range(1, n_vehicles + 1):
        heading = rng.uniform(-np.pi, np.pi)
        speed = rng.uniform(5.0, 15.0)  # m/s
        length, width = rng.uniform(4.0, 5.5), rng.uniform(1.7, 2.1)
        frames = np.arange(first_frame, first_frame + n_frames) + car  # staggered
        t = frames / scenario.fps
        s = speed * (t - t.mean())
        x = float(cx) + rng.uniform(-15, 15) + s * np.cos(heading)
        y = float(cy) + rng.uniform(-15, 15) + s * np.sin(heading)
        rows.append(pd.DataFrame({
            "t": t, "frame": frames, "car_id": car, "x": x, "y": y,
            "heading": heading, "speed": speed, "length": length, "width": width,
        }))
    return tr.conform(pd.concat(rows, ignore_index=True))


def citysim_frame(tracks: pd.DataFrame, site: str = "intersection_a", *,
                  latlon: bool = True) -> pd.DataFrame:
    """The 48-column CitySim frame of ``tracks``, frame-major (laneId by the real polygons)."""
    scenario = load_scenario(site)
    polygons = site_lane_polygons(scenario) if scenario.lanes_path else None
    return citysim_table(tracks, scenario.georef, polygons, with_latlon=latlon).reset_index(
        drop=True)


def write_csv(path: str | Path, frame: pd.DataFrame) -> Path:
    """Write a CitySim frame as CSV (creates folders)."""
    return write_citysim_csv(path, frame)


def write_recording(root: str | Path, site: str = "intersection_a", *, segments: int = 2,
                    name: str = "IntersectionA", **kwargs) -> Path:
    """A CitySim-layout folder ``root/Trajectories/<name>-NN.csv`` with ``segments`` files."""
    root = Path(root)
    for i in range(1, segments + 1):
        tracks = make_tracks(site, seed=i, **kwargs)
        write_csv(root / "Trajectories" / f"{name}-{i:02d}.csv", citysim_frame(tracks, site))
    return root
