"""Scenario files (``scenarios/<site>.toml``): load, validate, and the site registry.

A scenario is declarative data: what the site is, where its files are, how its CitySim files are
laid out, its approximate georeference and per-part settings (``[build]``, ``[synthesize]``, ...).
Paths inside a scenario are relative to the TOML file. Parts of the package read their own
section through :meth:`Scenario.section`.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from citysim_twin.errors import ScenarioError
from citysim_twin.geo import Georeference
from citysim_twin.paths import scenarios_dir

DEFAULT_SIGNAL_COLUMNS = ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT")
FIT_FROM_DATA = "fit from data"


@dataclass(frozen=True)
class SignalFormat:
    """How a site's signal CSV encodes the eight movements.

    ``layout`` is ``"columns"`` (one column per movement, named in ``columns``) or ``"string"``
    (one column ``string_column`` holding an 8-character state string in ``movements`` order).
    ``states`` maps the file's codes (e.g. ``"r"`` or ``"0"``) to SUMO-style ``r``/``y``/``g``.
    """

    movements: tuple[str, ...] = DEFAULT_SIGNAL_COLUMNS
    columns: tuple[str, ...] = DEFAULT_SIGNAL_COLUMNS
    layout: str = "columns"
    string_column: str = "state"
    states: dict[str, str] = field(default_factory=lambda: {"r": "r", "y": "y", "g": "g"})


@dataclass(frozen=True)
class Scenario:
    """One site's resolved scenario."""

    name: str
    path: Path
    paper_name: str
    repo_name: str
    kind: str  # "intersection" | "freeway"
    signalized: bool
    frame_size_px: tuple[int, int]
    fps: float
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

    def section(self, name: str) -> dict[str, Any]:
        """A raw TOML section (``{}`` when absent), e.g. ``scenario.section("build")``."""
        value = self.raw.get(name, {})
        return value if isinstance(value, dict) else {}

    def resolve(self, relative: str | Path) -> Path:
        """A path from the scenario file, resolved relative to the file's folder."""
        p = Path(relative)
        return p if p.is_absolute() else (self.path.parent / p).resolve()

    @property
    def sample_dir(self) -> Path | None:
        """The bundled short sample recording (CitySim folder layout), if any."""
        rel = self.section("data").get("sample")
        return self.resolve(rel) if rel else None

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
            "georeference": self.georef.describe() | {"note": self.georef_note},
        }


def list_sites() -> list[str]:
    """Names of the bundled sites (scenario file stems), sorted."""
    return sorted(p.stem for p in scenarios_dir().glob("*.toml"))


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
    return _parse(path.resolve(), raw)


def _parse(path: Path, raw: dict[str, Any]) -> Scenario:
    problems: list[str] = []

    def get(section: str, key: str, typ: type | tuple, default: Any = ..., where=raw) -> Any:
        sec = where.get(section, {})
        if key not in sec:
            if default is ...:
                problems.append(f"[{section}] {key} is required")
                return None
            return default
        value = sec[key]
        if not isinstance(value, typ) or (isinstance(value, bool) and bool not in _as_tuple(typ)):
            problems.append(f"[{section}] {key} = {value!r} has the wrong type")
            return None if default is ... else default
        return value

    name = get("site", "name", str, path.stem)
    paper_name = get("site", "paper_name", str)
    repo_name = get("site", "repo_name", str)
    kind = get("site", "kind", str)
    if kind not in (None, "intersection", "freeway"):
        problems.append(f"[site] kind = {kind!r} must be 'intersection' or 'freeway'")
    signalized = get("site", "signalized", bool, False)
    width = get("frame", "width_px", int)
    height = get("frame", "height_px", int)
    fps = float(get("frame", "fps", (int, float), 30.0))

    px_raw = raw.get("scale", {}).get("px_per_m", FIT_FROM_DATA)
    px_known = bool(raw.get("scale", {}).get("known", False))
    px_per_m: float | None
    if isinstance(px_raw, str):
        if px_raw != FIT_FROM_DATA:
            problems.append(f"[scale] px_per_m must be a number or '{FIT_FROM_DATA}'")
        px_per_m = None
    elif isinstance(px_raw, (int, float)) and px_raw > 0:
        px_per_m = float(px_raw)
    else:
        problems.append("[scale] px_per_m must be positive")
        px_per_m = None
    estimate = raw.get("scale", {}).get("estimate_px_per_m", px_per_m)

    data = raw.get("data", {})
    folder_names = tuple(data.get("folder_names", [repo_name] if repo_name else []))
    traj_patterns = tuple(data.get("trajectory_patterns", ["*-[0-9][0-9].csv"]))
    signal_patterns = tuple(data.get("signal_patterns", []))

    lanes_rel = raw.get("lanes", {}).get("file")
    lanes_path = (path.parent / lanes_rel).resolve() if lanes_rel else None
    if lanes_path is not None and not lanes_path.is_file():
        problems.append(f"[lanes] file {lanes_rel!r} not found (resolved to {lanes_path})")

    signal_format = None
    if "signals" in raw:
        s = raw["signals"]
        movements = tuple(s.get("movements", DEFAULT_SIGNAL_COLUMNS))
        columns = tuple(s.get("columns", movements))
        if len(columns) != len(movements):
            problems.append("[signals] columns and movements must have the same length")
        layout = s.get("layout", "columns")
        if layout not in ("columns", "string"):
            problems.append("[signals] layout must be 'columns' or 'string'")
        states = dict(s.get("states", {"r": "r", "y": "y", "g": "g"}))
        bad = {k: v for k, v in states.items() if v not in ("r", "y", "g")}
        if bad:
            problems.append(f"[signals] states must map to r/y/g, got {bad}")
        signal_format = SignalFormat(
            movements=movements,
            columns=columns,
            layout=layout,
            string_column=s.get("string_column", "state"),
            states={str(k): str(v) for k, v in states.items()},
        )

    g = raw.get("georeference", {})
    georef = None
    try:
        anchor = tuple(g.get("anchor_px", [width / 2 if width else 0, height / 2 if height else 0]))
        if estimate is None or not math.isfinite(float(estimate)):
            problems.append("[scale] a px_per_m or estimate_px_per_m is needed for the georeference")
            estimate = 10.0
        georef = Georeference.from_anchor(
            origin_lat=float(g["origin_lat"]),
            origin_lon=float(g["origin_lon"]),
            px_per_m=float(estimate),
            image_x_bearing_deg=float(g.get("image_x_bearing_deg", 0.0)),
            anchor_px=(float(anchor[0]), float(anchor[1])),
            approximate=bool(g.get("approximate", True)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        problems.append(f"[georeference] origin_lat/origin_lon/anchor_px are required ({exc})")

    if problems:
        raise ScenarioError(f"{path}: invalid scenario:\n  " + "\n  ".join(problems))
    return Scenario(
        name=name,
        path=path,
        paper_name=paper_name,
        repo_name=repo_name,
        kind=kind,
        signalized=signalized,
        frame_size_px=(width, height),
        fps=fps,
        px_per_m=px_per_m,
        px_per_m_known=px_known,
        folder_names=folder_names,
        trajectory_patterns=traj_patterns,
        signal_patterns=signal_patterns,
        lanes_path=lanes_path,
        signal_format=signal_format,
        georef=georef,
        georef_note=str(g.get("note", "")),
        raw=raw,
    )


def _as_tuple(t: type | tuple) -> tuple:
    return t if isinstance(t, tuple) else (t,)
