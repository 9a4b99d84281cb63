"""A recording path given where a command takes a SITE (``replay FOLDER``, ``conflicts
FOLDER``, ``calibrate FOLDER``): :func:`site_and_data` turns it into the site it belongs to and
``--data``, or says what to do."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import pandas as pd

from citysim_twin.errors import CitySimTwinError, UserInputError, display_path
from citysim_twin.pipeline.datasets import is_dataset_reference
from citysim_twin.pipeline.info import infer_site
from citysim_twin.scenario import list_sites, load_scenario

log = logging.getLogger(__name__)


NEAR_SITE_M = 2000.0
"""A recording whose median ``carCenterLat``/``carCenterLon`` lies within this distance [m] of a
site's georeference origin is said to match that site's layout (:func:`site_near`)."""


def site_near(path: Path, rows: int = 2000) -> tuple[str, float] | None:
    """(bundled site, distance [m]) whose georeference origin is nearest the WGS84 position of a
    CitySim recording folder or file (median of the first ``rows`` rows' ``carCenterLat/Lon`` of
    its first trajectory file), when within :data:`NEAR_SITE_M`; None when it cannot tell (no
    such columns, unreadable, nothing near)."""
    files = [path] if path.is_file() else sorted(
        p for pattern in ("*.csv", "*.csv.gz", "Trajectories/*.csv", "Trajectories/*.csv.gz")
        for p in path.glob(pattern) if not p.name.startswith("."))
    if not files:
        return None
    try:
        head = pd.read_csv(files[0], nrows=rows, usecols=["carCenterLat", "carCenterLon"])
        lat, lon = float(head["carCenterLat"].median()), float(head["carCenterLon"].median())
    except (OSError, ValueError, KeyError, UnicodeDecodeError, EOFError):
        return None
    if not (math.isfinite(lat) and math.isfinite(lon)):
        return None
    best: tuple[str, float] | None = None
    for name in list_sites():
        try:
            g = load_scenario(name).georef
        except CitySimTwinError:
            continue
        d = 6371000.0 * math.hypot(math.radians(lat - g.origin_lat),
                                   math.radians(lon - g.origin_lon) * math.cos(math.radians(lat)))
        if d <= NEAR_SITE_M and (best is None or d < best[1]):
            best = (name, d)
    return best


def site_and_data(site: Any, data: Any, command: str) -> tuple[Any, Any]:
    """(SITE, ``--data``) of a job whose SITE may be a CitySim recording folder or file (not a
    ``.toml``, not another dataset's recording): a folder holding one scenario ``.toml`` is that
    site; else the bundled site its name tells (a folder or
    parent named as the site's CitySim folder, e.g. ``IntersectionA/Trajectories``) with the
    path as ``--data``; a path whose site cannot be told is a :class:`UserInputError` saying
    what to do for ``command`` (``site init``, or ``SITE --data PATH``)."""
    if not isinstance(site, str):
        return site, data
    path = Path(site)
    if site in list_sites() or path.suffix == ".toml" or not path.exists() \
            or is_dataset_reference(site):
        return site, data
    shown = display_path(path)
    tomls = sorted(path.glob("*.toml")) if path.is_dir() else []
    if len(tomls) == 1:  # a folder of `site init`: its scenario
        log.info("%s: the site %s", shown, display_path(tomls[0]))
        return str(tomls[0]), data
    if data is not None:
        raise UserInputError(f"{shown}: a recording given as SITE, and --data {data}: give the "
                             "site (name or .toml) as SITE and the recording with --data")
    try:
        scenario = infer_site(path.resolve())
    except UserInputError:
        near = site_near(path)
        hint = "" if near is None else (
            f"; its Lat/Lon lie {near[1]:.0f} m from site {near[0]}'s: `citysim-twin {command} "
            f"{near[0]} --data {shown}`")
        raise UserInputError(
            f"{shown}: a recording folder or file, not a site, and its name does not tell which "
            f"bundled site it is from. Describe it: `citysim-twin site init {shown} --name NAME` "
            f"(then `citysim-twin {command} NAME.toml`), or name its site: "
            f"`citysim-twin {command} SITE --data {shown}` (sites: {', '.join(list_sites())})"
            f"{hint}") from None
    log.info("%s: a recording of site %s (by its folder name); read as `%s --data %s`", shown,
             scenario.name, scenario.name, shown)
    return scenario.name, str(site)
