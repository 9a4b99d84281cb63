"""Load a scenario file into a :class:`Scenario`, every problem of the file reported at once.

Each section is read into its dataclass (:mod:`citysim_twin.scenario.sections`) by the schema
reader; then the few checks that need several sections run (lane file exists, a scale for the
georeference) and the flat attributes the rest of the package reads are derived. Paths in the
file are resolved relative to the file's folder.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from citysim_twin.errors import ScenarioError
from citysim_twin.geo import Georeference
from citysim_twin.paths import scenarios_dir
from citysim_twin.scenario.schema import Problems, SectionT, read_table, record_unknown_sections, toml_literal
from citysim_twin.scenario.sections import (
    FIT_FROM_DATA,
    SCENARIO_SECTIONS,
    BuildSection,
    DataSection,
    FrameSection,
    GeoreferenceSection,
    LanesSection,
    ScaleSection,
    SignalFormat,
    SiteSection,
)


@dataclass(frozen=True)
class Scenario:
    """One site's resolved scenario.

    The flat attributes (``fps``, ``frame_size_px``, ``lanes_path``, ...) are what the package
    reads; the typed sections (``site``, ``frame``, ``build``, ...) hold every key of the file as
    validated, and ``raw`` the file's tables as parsed.
    """

    name: str
    path: Path
    paper_name: str
    repo_name: str
    kind: str  # "intersection" | "freeway" | "roundabout"
    signalized: bool
    frame_size_px: tuple[int, int]
    fps: float  # [1/s]
    px_per_m: float | None  # None = fit from data
    px_per_m_known: bool
    folder_names: tuple[str, ...]
    trajectory_patterns: tuple[str, ...]
    signal_patterns: tuple[str, ...]
    lanes_path: Path | None
    signal_format: SignalFormat | None
    georef: Georeference
    georef_note: str
    raw: dict[str, Any]
    site: SiteSection
    data: DataSection
    frame: FrameSection
    scale: ScaleSection
    lanes: LanesSection
    georeference: GeoreferenceSection
    build: BuildSection

    def section(self, name: str) -> dict[str, Any]:
        """A raw TOML section (``{}`` when absent), e.g. ``scenario.section("build")``."""
        value = self.raw.get(name, {})
        return value if isinstance(value, dict) else {}

    def resolve(self, relative: str | Path) -> Path:
        """A path from the scenario file, resolved relative to the file's folder."""
        p = Path(relative)
        return p if p.is_absolute() else (self.path.parent / p).resolve()

    @property
    def requires_data(self) -> bool:
        """The package ships no recording of this site: commands need the user's (``--data``)."""
        return self.data.requires_data

    @property
    def recording_dir(self) -> Path | None:
        """The site's own recording (``[data] recording``, resolved), if the file names one."""
        return self.resolve(self.data.recording) if self.data.recording else None

    @property
    def lanes_source(self) -> str:
        """``"file"`` (``[lanes] file``) or ``"inferred from tracks"``."""
        return self.lanes.lanes_source

    @property
    def has_synthetic_sample(self) -> bool:
        """A synthetic recording can be made (``[synthesize]``) or is bundled (``[data] sample``)."""
        return bool(self.section("synthesize")) or self.data.sample is not None

    @property
    def sample_dir(self) -> Path | None:
        """The bundled short sample recording (CitySim folder layout), if any."""
        return self.resolve(self.data.sample) if self.data.sample else None

    def describe(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "paper_name": self.paper_name,
            "repo_name": self.repo_name,
            "kind": self.kind,
            "signalized": self.signalized,
            "frame_size_px": list(self.frame_size_px),
            "fps": self.fps,
            "px_per_m": self.px_per_m if self.px_per_m is not None else FIT_FROM_DATA,
            "px_per_m_known": self.px_per_m_known,
            "lanes_file": str(self.lanes_path) if self.lanes_path else None,
            "lanes_source": self.lanes_source,
            "requires_data": self.requires_data,
            "data": "user" if self.requires_data else "bundled",
            "synthetic_sample": self.has_synthetic_sample,
            "georeference": self.georef.describe() | {"note": self.georef_note},
        }


def list_sites() -> list[str]:
    """Names of every site with a scenario file in the package (file stems), sorted: those with
    bundled data and those that need the user's recording (``[data] requires_data``)."""
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


def bundled_sites() -> list[str]:
    """Names of the sites whose data the package ships (lane polygons, synthetic samples)."""
    return [name for name in list_sites() if not _requires_data(scenarios_dir() / f"{name}.toml")]


def _requires_data(path: Path) -> bool:
    """``[data] requires_data`` of a scenario file, read without validating the rest."""
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
        return False
    data = raw.get("data", {})
    return isinstance(data, dict) and data.get("requires_data") is True


def load_scenario(site_or_path: str | Path) -> Scenario:
    """Load a bundled site by name (``intersection_a``) or a scenario TOML by path."""
    p = Path(site_or_path)
    if p.suffix == ".toml":
        path = p
    else:
        path = scenarios_dir() / f"{site_or_path}.toml"
        if not path.is_file():
            raise ScenarioError(
                f"unknown site '{site_or_path}'; known sites: {', '.join(list_sites())} "
                "(or give a path to a scenario .toml)"
            )
    if not path.is_file():
        raise ScenarioError(f"{path}: scenario file not found")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: not valid TOML: {exc}") from None
    return parse_scenario(path, raw)


def parse_scenario(path: Path, raw: dict[str, Any]) -> Scenario:
    """The :class:`Scenario` of the parsed TOML ``raw`` read from ``path`` (all problems at once)."""
    problems = Problems(path)
    record_unknown_sections(raw, SCENARIO_SECTIONS, problems)
    if "synthesize" in raw and not isinstance(raw["synthesize"], dict):
        problems.add("synthesize", "", f"expected a table, got {toml_literal(raw['synthesize'])}")

    def read(cls: type[SectionT], name: str) -> SectionT | None:
        """Section ``name`` (an absent section reads as an empty table: defaults only)."""
        return read_table(cls, raw.get(name, {}), name, problems)

    site = read(SiteSection, "site")
    data = read(DataSection, "data")
    frame = read(FrameSection, "frame")
    scale = read(ScaleSection, "scale")
    lanes = read(LanesSection, "lanes")
    signals = read(SignalFormat, "signals") if "signals" in raw else None
    geo = read(GeoreferenceSection, "georeference")
    build = read(BuildSection, "build")

    lanes_file = lanes.file if lanes is not None else None
    lanes_path = (path.resolve().parent / lanes_file).resolve() if lanes_file else None
    if lanes_path is not None and not lanes_path.is_file():
        problems.add("lanes", "file", f"{lanes_file!r} not found (resolved to {lanes_path})")

    px_per_m = scale.px_per_m if scale is not None and scale.px_per_m != FIT_FROM_DATA else None
    estimate = scale.estimate_px_per_m if scale is not None and scale.estimate_px_per_m else px_per_m
    if scale is not None and estimate is None:
        problems.add("scale", "estimate_px_per_m",
                     "a number px_per_m or an estimate_px_per_m is needed for the georeference")

    problems.raise_if_any()
    # no problem recorded: every section was read, and a scale was found
    assert site and data and frame and scale and lanes and geo and build and estimate
    width, height = frame.width_px, frame.height_px
    anchor = geo.anchor_px or (width / 2, height / 2)
    georef = Georeference.from_anchor(
        origin_lat=geo.origin_lat,
        origin_lon=geo.origin_lon,
        px_per_m=float(estimate),
        image_x_bearing_deg=geo.image_x_bearing_deg,
        anchor_px=(float(anchor[0]), float(anchor[1])),
        approximate=geo.approximate,
    )
    folder_names = data.folder_names if data.folder_names is not None else (site.repo_name,)
    return Scenario(
        name=site.name or path.stem,
        path=path.resolve(),
        paper_name=site.paper_name,
        repo_name=site.repo_name,
        kind=site.kind,
        signalized=site.signalized,
        frame_size_px=(width, height),
        fps=frame.fps,
        px_per_m=float(px_per_m) if px_per_m is not None else None,
        px_per_m_known=scale.known,
        folder_names=folder_names,
        trajectory_patterns=data.trajectory_patterns,
        signal_patterns=data.signal_patterns,
        lanes_path=lanes_path,
        signal_format=signals,
        georef=georef,
        georef_note=geo.note,
        raw=raw,
        site=replace(site, name=site.name or path.stem),
        data=replace(data, folder_names=folder_names),
        frame=frame,
        scale=scale,
        lanes=lanes,
        georeference=replace(geo, anchor_px=(float(anchor[0]), float(anchor[1]))),
        build=build,
    )
