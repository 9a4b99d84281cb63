"""Test/benchmark helper: a copy of a bundled scenario without its lane file.

Building or replaying the copy makes :func:`citysim_twin.pipeline.lanes.site_with_lanes` infer
the lanes from the recording (the site's SYNTHETIC sample unless a recording is given), as for
a site of which only trajectories are known.
"""

from __future__ import annotations

import re
from pathlib import Path

from citysim_twin.paths import networks_dir, scenarios_dir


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
