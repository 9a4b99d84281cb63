"""What every job shares: the result type and the progress callback.

A job's result carries ``report`` (the dict written as its JSON report) and ``outputs`` (file
name or role → path of what it wrote). Long jobs take ``progress``: a factory
``progress(description, total) → context manager yielding advance(n)`` (the CLI passes
:func:`citysim_twin.console.progress_task`); without one they only log. Where a job writes:
:func:`site_folder` (``<out>/<name>`` after checking the name is one safe path component and
``out`` a writable folder).
"""

from __future__ import annotations

import math
import os
import re
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from citysim_twin.errors import ScenarioError, UserInputError, display_path
from citysim_twin.export.frame import proj_origin
from citysim_twin.network.netxml import read_location
from citysim_twin.pipeline.datasets import dataset_site, is_dataset_reference
from citysim_twin.scenario import Scenario, load_scenario, parse_scenario

Advance = Callable[[int], None]
"""Called with the number of work units just finished."""
Progress = Callable[[str, "float | None"], AbstractContextManager[Advance]]
"""``progress(description, total)`` → context manager yielding an :data:`Advance`."""


@contextmanager
def no_progress(description: str, total: float | None) -> Iterator[Advance]:
    """The default :data:`Progress`: nothing shown."""
    del description, total

    def advance(n: int = 1) -> None:
        del n

    yield advance


@dataclass
class JobResult:
    """A finished job: its report (as written to its JSON file) and the files it wrote."""

    report: dict
    outputs: dict[str, Path] = field(default_factory=dict)


SAFE_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$")
"""A name that becomes one path component: safe characters, no leading dot, at most 64."""


def check_name(name: str | None, what: str) -> str:
    """``name`` when it is one safe path component (:data:`SAFE_NAME`), else ``UserInputError``.

    Every option or scenario value that becomes a folder or file name goes through here, so that
    nothing is ever written outside ``<out>`` (``..``, ``a/b``, an absolute path, ``.``).
    """
    if name is None or not SAFE_NAME.match(name):
        raise UserInputError(
            f"{what} {name!r}: a name must be one path component of letters, digits, '.', '_' "
            "and '-', not starting with '.', at most 64 characters"
        )
    return name


def check_out_root(out: str | Path, option: str = "--out") -> Path:
    """``out`` when it is (or can be created as) a writable folder, else ``UserInputError``."""
    out = Path(out)
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        culprit = "is a file, not a folder" if existing == out else f"{existing} is not a folder"
        raise UserInputError(f"{option} {display_path(out)}: {culprit}")
    if not os.access(existing, os.W_OK | os.X_OK):
        culprit = "the folder is read-only" if existing == out else f"{existing} is read-only"
        raise UserInputError(f"{option} {display_path(out)}: {culprit} (no permission to write)")
    return out


def site_folder(out: str | Path, name: str, what: str = "site name") -> Path:
    """``<out>/<name>``: the output folder of a job, after checking ``out`` and ``name``."""
    return check_out_root(out) / check_name(name, what)


def load_site(site: str | Path) -> Scenario:
    """The scenario of a site name or ``.toml``, its name checked as a path component (it names
    ``<out>/<site>/`` and the cache's ``samples/<site>/``, ``networks/<site>/``)."""
    if is_dataset_reference(site):  # a recording of another dataset: its own site (issue 19)
        scenario = dataset_site(site).scenario
    else:
        scenario = load_scenario(site)
    check_name(scenario.name, f"site name (of {site})")
    return scenario


def plain_build_net(site: str | Path, out: str | Path | None,
                    network: str | Path | None = None) -> Path | None:
    """The net a name that is no scenario stands for: ``network`` (a ``.net.xml`` or a build
    folder), else the build ``<out>/<site>/<site>.net.xml`` (``citysim-twin build --osm FILE
    --name SITE --out OUT``), else None."""
    if network is not None:
        p = Path(network)
        if p.is_file():
            return p
        if not p.is_dir():
            if p.name.endswith(".net.xml"):
                raise UserInputError(f"{display_path(p)}: network file not found (--network)")
            return None  # a folder still to build in
        nets = sorted(p.glob("*.net.xml")) if p.is_dir() else []
        own = [n for n in nets if n.name == f"{Path(site).name}.net.xml"]
        found = own or nets
        return found[0] if found else None
    if out is None or not SAFE_NAME.match(str(site)):
        return None
    folder = Path(out) / str(site)
    net = folder / f"{site}.net.xml"
    return net if net.is_file() and (folder / "build_report.json").is_file() else None


NET_SCENARIO = "plain network"
"""How a :func:`net_scenario`'s description starts (:func:`is_net_scenario`)."""


def is_net_scenario(scenario: Scenario) -> bool:
    """True for the :func:`net_scenario` of a bare network (no site, no drone frame)."""
    return str(scenario.raw.get("site", {}).get("description", "")).startswith(NET_SCENARIO)


def net_scenario(name: str, net_file: Path) -> Scenario:
    """A scenario for a bare network (a plain OSM build): the "drone frame" is the net's
    bounding box at 1 px/m, image +X east, its georeference the net's own local transverse
    Mercator (exact, not approximate). Enough for jobs on the net alone (export, cosim flows);
    a recording needs its own scenario (``citysim-twin site init``)."""
    check_name(name, "site name")
    location = read_location(net_file)
    origin = proj_origin(location.proj)
    if origin is None:
        raise UserInputError(
            f"{display_path(net_file)}: the network has no local tmerc projection "
            f"(projParameter {location.proj!r}); build it with citysim-twin build --osm FILE "
            "--name NAME, or netconvert --proj '+proj=tmerc +lat_0=... +lon_0=...'")
    ox, oy = location.net_offset
    try:
        x0, y0, x1, y1 = (float(v) for v in location.attrib["convBoundary"].split(","))
    except (KeyError, ValueError):
        x0, y0, x1, y1 = 0.0, 0.0, 1000.0, 1000.0
    e0, n1 = x0 - ox, y1 - oy  # local coordinates of the image's top-left corner
    raw = {
        "site": {"name": name, "paper_name": name, "repo_name": name, "kind": "intersection",
                 "description": f"{NET_SCENARIO} {net_file.name} (no recording)"},
        "frame": {"width_px": max(1, math.ceil(x1 - x0)), "height_px": max(1, math.ceil(y1 - y0)),
                  "fps": 30.0},
        "scale": {"px_per_m": 1.0, "known": True},
        "georeference": {"origin_lat": origin[0], "origin_lon": origin[1],
                         "anchor_px": [-e0, n1], "image_x_bearing_deg": 90.0,
                         "approximate": False,
                         "note": f"the network's own projection ({net_file.name})"},
    }
    return parse_scenario(net_file, raw)


def load_site_or_net(site: str | Path, out: str | Path | None = None,
                     network: str | Path | None = None) -> Scenario:
    """:func:`load_site`, or, for a name that is no site, the :func:`net_scenario` of the net it
    names (:func:`plain_build_net`: ``network`` or ``<out>/<site>/``, a plain OSM build)."""
    try:
        return load_site(site)
    except ScenarioError as exc:
        if str(site).endswith(".toml"):
            raise
        net = plain_build_net(site, out, network)
        if net is None:
            raise ScenarioError(
                f"{exc} (nor a network built with `citysim-twin build --osm FILE --name {site}"
                f"{'' if out is None else f' --out {display_path(Path(out))}'}`)") from None
        return net_scenario(check_name(str(site), "SITE"), net)


def needs_scenario(scenario: Scenario, what: str) -> None:
    """Refuse a recording job on a bare network's :func:`net_scenario` (its frame is no drone
    frame), naming what to do instead."""
    if is_net_scenario(scenario):
        raise UserInputError(
            f"{scenario.name} is a plain network build, not a site: {what} needs the recording's "
            f"site; describe it with `citysim-twin site init DATA --name {scenario.name}` and "
            f"give {scenario.name}.toml (with --network {display_path(scenario.path)} or the same "
            "--out)")
