"""The sections of a scenario file, one frozen dataclass each, declared with :func:`setting`.

Each field is one key: its type, unit, default and meaning here are what ``docs/scenario.md``
shows. Paths are strings as written in the file; :class:`~citysim_twin.scenario.Scenario`
resolves them relative to the scenario file's folder. ``[synthesize]`` is read by its owner,
:mod:`citysim_twin.synth.config`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

from citysim_twin.scenario.schema import NON_NEGATIVE, POSITIVE, Check, in_range, setting

DEFAULT_SIGNAL_COLUMNS = ("SBL", "SBT", "WBL", "WBT", "NBL", "NBT", "EBL", "EBT")
FIT_FROM_DATA = "fit from data"
SITE_KINDS = ("intersection", "freeway", "roundabout")
"""The kinds of site a scenario may describe."""
DEFAULT_TRAJECTORY_PATTERNS = ("*-[0-9][0-9].csv", "*-[0-9][0-9].csv.gz", "*-[0-9][0-9].parquet")
"""Trajectory file names looked for by default: CitySim's ``<Site>-NN.csv``, and the gzipped CSV
and Parquet copies (``synthesize`` writes ``.csv.gz``)."""
LANES_FROM_FILE = "file"
LANES_INFERRED = "inferred from tracks"
SIGNAL_CODES = ("r", "y", "g")
POLYGON_INDEX = Check("a polygon index (0, 1, ...)", lambda k: str(k).isdigit())


def _range_problems(section: Any, names: tuple[str, ...]) -> list[tuple[str, str]]:
    """(key, message) for every ``[first, last]`` range field of ``section`` with first > last."""
    out = []
    for name in names:
        value = getattr(section, name)
        if value is not None and value[0] > value[1]:
            out.append((name, f"expected [first, last] with first <= last, got {list(value)}"))
    return out


@dataclass(frozen=True, kw_only=True)
class SiteSection:
    """What the site is."""

    name: str | None = setting(None, doc="site name, used in output folder and file names",
                               default_text="the file name without `.toml`")
    paper_name: str = setting(doc="name of the site in the CitySim paper, e.g. \"Intersection A\"")
    repo_name: str = setting(doc="name of the site's folder in the CitySim release")
    kind: Literal["intersection", "freeway", "roundabout"] = setting(doc="the kind of site")
    signalized: bool = setting(False, doc="the site has traffic lights driven by a signal log")
    description: str = setting("", doc="free text for people")


@dataclass(frozen=True, kw_only=True)
class DataSection:
    """How the site's CitySim files are laid out (see ``citysim-twin info``)."""

    folder_names: tuple[str, ...] | None = setting(
        None, doc="names the recording's folder may have", default_text="`[repo_name]`")
    trajectory_patterns: tuple[str, ...] = setting(
        DEFAULT_TRAJECTORY_PATTERNS, doc="glob patterns of the trajectory files inside that folder")
    signal_patterns: tuple[str, ...] = setting((), doc="glob patterns of the signal log files")
    sample: str | None = setting(
        None, doc="folder of the bundled short sample recording (path relative to the scenario file)")
    recording: str | None = setting(
        None, doc="the site's own recording (a CitySim folder or trajectory file), path relative "
        "to the scenario file: what commands read when no `--data` is given (written by "
        "`citysim-twin site init`)")
    requires_data: bool = setting(
        False, doc="the package ships no recording of this site (no sample, no synthetic "
        "demand): every command on it needs the user's recording (`--data FOLDER`)")

    def validate(self) -> list[tuple[str, str]]:
        if self.requires_data and self.sample:
            return [("requires_data", "a site that requires the user's data has no bundled "
                                      "`sample`; remove one of the two")]
        return []


@dataclass(frozen=True, kw_only=True)
class FrameSection:
    """The drone video frame the pixel coordinates refer to."""

    width_px: int = setting(doc="frame width", unit="px", check=POSITIVE)
    height_px: int = setting(doc="frame height", unit="px", check=POSITIVE)
    fps: float = setting(30.0, doc="frame rate of the recording (frameNum / fps = time)",
                         unit="1/s", check=POSITIVE)


@dataclass(frozen=True, kw_only=True)
class ScaleSection:
    """Pixels per metre of the frame."""

    px_per_m: float | Literal["fit from data"] = setting(
        FIT_FROM_DATA, doc="published scale, or \"fit from data\" (fitted from each recording's "
        "pixel and feet columns)", unit="px/m", check=POSITIVE)
    estimate_px_per_m: float | None = setting(
        None, doc="scale used for the approximate georeference when px_per_m is fitted",
        unit="px/m", check=POSITIVE, default_text="`px_per_m` when it is a number")
    known: bool = setting(False, doc="px_per_m is a published value (not an estimate)")


@dataclass(frozen=True, kw_only=True)
class LanesSection:
    """The site's lane polygon file and the roles of its polygons.

    Freeways list polygon indices per role (``mainline``, ``auxiliary``, ``ramps``);
    intersections give inclusive ``[first, last]`` ranges (``approach``, ``right_turn_channels``,
    ``junction_regions``).
    """

    file: str | None = setting(
        None, doc="CitySim lane polygon file (.npy), path relative to the scenario file; must exist")
    source: Literal["file", "inferred from tracks"] | None = setting(
        None, doc="where the lane polygons come from: the `file`, or \"inferred from tracks\" "
        "(lanes inferred from the recording by `citysim-twin lanes infer`, for sites without a "
        "lane file)", default_text="\"file\" when `file` is given, else \"inferred from tracks\"")
    count: int | None = setting(
        None, doc="number of polygons in the file; a lane file with another count is refused",
        check=POSITIVE)
    mainline: tuple[int, ...] = setting((), doc="freeway: mainline polygons", check=NON_NEGATIVE)
    auxiliary: tuple[int, ...] = setting((), doc="freeway: auxiliary (weaving) lane polygons",
                                         check=NON_NEGATIVE)
    ramps: tuple[int, ...] = setting((), doc="freeway: ramp polygons", check=NON_NEGATIVE)
    approach: tuple[int, int] | None = setting(
        None, doc="intersection: approach-lane polygons [first, last]", check=NON_NEGATIVE)
    right_turn_channels: tuple[int, int] | None = setting(
        None, doc="intersection: right-turn channel polygons [first, last]", check=NON_NEGATIVE)
    junction_regions: tuple[int, int] | None = setting(
        None, doc="intersection: movement regions inside the junction [first, last]",
        check=NON_NEGATIVE)

    @property
    def lanes_source(self) -> str:
        """``"file"`` or ``"inferred from tracks"`` (the key, or its default)."""
        if self.source is not None:
            return self.source
        return LANES_FROM_FILE if self.file else LANES_INFERRED

    def validate(self) -> list[tuple[str, str]]:
        out = _range_problems(self, ("approach", "right_turn_channels", "junction_regions"))
        if self.source == LANES_FROM_FILE and not self.file:
            out.append(("source", "\"file\" needs a lane `file`"))
        return out


NEMA_DEFAULT_PHASES = {"1": "NBL", "2": "SBT", "3": "EBL", "4": "WBT",
                       "5": "SBL", "6": "NBT", "7": "WBL", "8": "EBT"}
"""NEMA dual-ring defaults (major street north/south): 2/6 major throughs, 1/5 major lefts (each
the left opposite its ring partner's through), 4/8 minor throughs, 3/7 minor lefts."""
NEMA_NUMBER = Check("a phase or overlap number (1 .. 16)", lambda k: str(k).isdigit()
                    and 1 <= int(k) <= 16)


@dataclass(frozen=True, kw_only=True)
class NemaMapping:
    """Controller phases and overlaps -> movements, for ATSPM event logs and UTDF plans."""

    phases: dict[str, str] = setting(
        NEMA_DEFAULT_PHASES, doc="NEMA phase number -> movement, e.g. { 2 = \"SBT\" }",
        keys=(NEMA_NUMBER,), default_text="1 NBL, 2 SBT, 3 EBL, 4 WBT, 5 SBL, 6 NBT, 7 WBL, 8 EBT")
    overlaps: dict[str, str] = setting(
        {}, doc="overlap number (A = 1, B = 2 ...) -> movement; wins over a phase of the same "
        "movement", keys=(NEMA_NUMBER,))
    device: str | None = setting(None, doc="controller (ATSPM SignalID) to read from a log of "
                                 "several", default_text="the only one in the log")


@dataclass(frozen=True)
class SignalFormat:
    """How a site's signal CSV encodes the eight movements.

    ``layout`` is ``"columns"`` (one column per movement, named in ``columns``) or ``"string"``
    (one column ``string_column`` holding an 8-character state string in ``movements`` order).
    ``states`` maps the file's codes (e.g. ``"r"`` or ``"0"``) to SUMO-style ``r``/``y``/``g``.
    """

    movements: tuple[str, ...] = setting(DEFAULT_SIGNAL_COLUMNS, doc="movement names, in order")
    columns: tuple[str, ...] = setting(DEFAULT_SIGNAL_COLUMNS, default_from="movements",
                                       doc="CSV column of each movement (layout \"columns\")")
    layout: Literal["columns", "string"] = setting(
        "columns", doc="one column per movement, or one column of state strings")
    string_column: str = setting("state", doc="the state-string column (layout \"string\")")
    states: dict[str, str] = setting(
        {"r": "r", "y": "y", "g": "g"}, doc="file code -> SUMO state",
        check=Check("one of 'r', 'y', 'g'", lambda v: v in SIGNAL_CODES))
    lights: dict[str, str] = setting(
        {}, doc="state-change logs: light column -> movement, e.g. { \"Traffic light 1\" = "
        "\"SBL\" }", default_text="the `columns`")
    nema: NemaMapping = setting(NemaMapping(), doc="ATSPM / UTDF phase mapping")

    def validate(self) -> list[tuple[str, str]]:
        if len(self.columns) != len(self.movements):
            return [("columns", f"expected as many columns as movements ({len(self.movements)}), "
                                f"got {len(self.columns)}")]
        out = []
        phases = {} if self.nema.phases == NEMA_DEFAULT_PHASES else self.nema.phases
        for key, table in (("lights", self.lights), ("nema.phases", phases),
                           ("nema.overlaps", self.nema.overlaps)):
            out += [(f"{key}.{k}", f"{m!r} is not one of the movements ({', '.join(self.movements)})")
                    for k, m in table.items() if m not in self.movements]
        return out


@dataclass(frozen=True, kw_only=True)
class GeoreferenceSection:
    """Where the frame is on Earth (approximate unless fitted from a recording)."""

    origin_lat: float = setting(doc="latitude of the anchor pixel", unit="deg",
                                check=in_range(-90, 90))
    origin_lon: float = setting(doc="longitude of the anchor pixel", unit="deg",
                                check=in_range(-180, 180))
    anchor_px: tuple[float, float] | None = setting(
        None, doc="the pixel (x, y) that sits at origin_lat/origin_lon", unit="px",
        default_text="the frame centre")
    image_x_bearing_deg: float = setting(0.0, doc="compass bearing of image +X (0 = north)",
                                         unit="deg", check=in_range(-360, 360))
    approximate: bool = setting(True, doc="the georeference is an estimate, not a survey")
    note: str = setting("", doc="where the numbers come from (shown by `info`)")


@dataclass(frozen=True, kw_only=True)
class BuildSection:
    """Network build inputs and switches (``citysim-twin build``); all optional."""

    reconstruction: bool = setting(False, doc="the OSM file is a reconstruction, not an extract")
    osm: str | None = setting(None, doc="OSM extract or reconstruction (.osm, .osm.gz, .osm.bz2), "
                              "path relative to the scenario file")
    signal_log: str | None = setting(None, doc="signal log CSV, path relative to the scenario file")
    netconvert_options: tuple[str, ...] = setting((), doc="extra netconvert import options")
    approach_lanes: tuple[int, int] | None = setting(
        None, doc="polygons to refine, [first, last] inclusive", check=NON_NEGATIVE,
        default_text="all (or `refine_lanes`)")
    refine_lanes: tuple[int, ...] | None = setting(
        None, doc="polygons to refine, listed (wins over approach_lanes)", check=NON_NEGATIVE,
        default_text="all")
    lane_roles: dict[str, str] = setting(
        {}, doc="role label of a polygon in the build report, e.g. { 3 = \"ramp\" }",
        keys=(POLYGON_INDEX,))
    carriageway_gap_m: float = setting(1.5, doc="lateral gap that separates carriageways",
                                       unit="m", check=POSITIVE)
    refine: bool = setting(True, doc="refine lanes from the polygons")
    stop_lines_from_polygons: bool = setting(
        True, doc="intersections: junction outline from the polygons' inner ends")
    rights: Literal["permissive", "with_through"] = setting(
        "permissive", doc="right turns: 'g' (yield) in every phase, or follow the through")
    signal_links: dict[str, tuple[int, ...]] = setting(
        {}, doc="movement -> link indices, overriding the geometry, e.g. { NBL = [15, 16] }",
        check=NON_NEGATIVE)
    tls_id: str | None = setting(None, doc="the traffic light the signal log drives",
                                 default_text="the one nearest the frame centre")

    def validate(self) -> list[tuple[str, str]]:
        return _range_problems(self, ("approach_lanes",))


SCENARIO_SECTIONS: dict[str, type | None] = {
    "site": SiteSection,
    "data": DataSection,
    "frame": FrameSection,
    "scale": ScaleSection,
    "lanes": LanesSection,
    "signals": SignalFormat,
    "georeference": GeoreferenceSection,
    "build": BuildSection,
    "synthesize": None,  # read by citysim_twin.synth.config
}
"""Every section a scenario file may have, in documentation order (None: read by its owner)."""
