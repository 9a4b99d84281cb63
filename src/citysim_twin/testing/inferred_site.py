"""Test/benchmark helpers: a copy of a bundled scenario without its lane file, and a noisy copy
of a recording.

Building or replaying the scenario copy makes :func:`citysim_twin.pipeline.lanes.site_with_lanes`
infer the lanes from the recording (the site's SYNTHETIC sample unless a recording is given), as
for a site of which only trajectories are known; :func:`noisy_recording` adds a detector's
position jitter and lost rows to a recording (the result is SYNTHETIC).
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

from citysim_twin.io.citysim import read_tracks
from citysim_twin.io.citysim_writer import citysim_table, write_citysim_csv
from citysim_twin.io.lanes import site_lane_polygons
from citysim_twin.paths import networks_dir, scenarios_dir
from citysim_twin.scenario import load_scenario
from citysim_twin.testing.dataset_factory import noisy


def without_lane_file(site: str, folder: Path) -> Path:
    """Write ``<folder>/<site>_inferred.toml``: scenario ``site`` with no ``[lanes]`` section and
    no ``[build] refine_lanes`` (which name polygons of the lane file), relative paths made
    absolute, named ``<site>_inferred``. Returns the path."""
    scenarios = scenarios_dir()
    text = (scenarios / f"{site}.toml").read_text(encoding="utf-8")
    text = re.sub(r"\n\[lanes\]\n.*?\n(?=\n\[)", "\n", text, flags=re.S)
    text = text.replace('"../networks/', f'"{networks_dir()}/')
    text = re.sub(r"^refine_lanes = .*\n", "", text, flags=re.M)
    text = text.replace('sample = "samples/', f'sample = "{scenarios}/samples/')
    text = text.replace(f'name = "{site}"', f'name = "{site}_inferred"', 1)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{site}_inferred.toml"
    path.write_text(text, encoding="utf-8")
    return path


def noisy_recording(site: str, source: Path, folder: Path, sigma_m: float, drop: float = 0.01,
                    seed: int = 17) -> Path:
    """Write a SYNTHETIC copy of recording ``source`` of ``site`` into ``folder`` (CitySim
    layout, one file per segment, its ``Signals/`` copied): box centres with Gaussian noise of
    ``sigma_m`` [m], a share ``drop`` of rows lost, boxes from length and width. Returns it."""
    scenario = load_scenario(site)
    tracks = read_tracks(source, scenario)[0]
    tracks = noisy(tracks.drop(columns=[c for c in tracks.columns if c[:2] in ("c1", "c2", "c3",
                                                                             "c4")]),
                   sigma_m, seed)
    tracks = tracks[np.random.default_rng(seed + 1).random(len(tracks)) >= drop]
    stem = scenario.section("data").get("folder_names", [scenario.name])[0]
    polygons = site_lane_polygons(scenario)
    for segment, rows in tracks.groupby("segment", sort=True):
        table = citysim_table(rows.reset_index(drop=True), scenario.georef, polygons)
        write_citysim_csv(folder / "Trajectories" / f"{stem}-{int(segment) + 1:02d}.csv",
                          table.reset_index(drop=True))
    if (source / "Signals").is_dir():
        shutil.copytree(source / "Signals", folder / "Signals", dirs_exist_ok=True)
    (folder / "SYNTHETIC.md").write_text(
        f"SYNTHETIC: {source.name} with {sigma_m} m position noise and {drop:.0%} of rows "
        "dropped (citysim_twin.testing.inferred_site.noisy_recording).\n", encoding="utf-8")
    return folder
