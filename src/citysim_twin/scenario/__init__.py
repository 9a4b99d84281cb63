"""Scenario files (``scenarios/<site>.toml``): load, validate, and the site registry.

A scenario is declarative data: what the site is, where its files are, how its CitySim files are
laid out, its approximate georeference and per-part settings (``[build]``, ``[synthesize]``, ...).
Paths inside a scenario are relative to the TOML file. Every section is a frozen dataclass
(:mod:`~citysim_twin.scenario.sections`) read by one schema mechanism
(:mod:`~citysim_twin.scenario.schema`): unknown keys, wrong types and values out of range are
errors naming the file, the section and the key. ``docs/scenario.md`` lists every key.
"""

from citysim_twin.scenario.load import (
    Scenario,
    bundled_sites,
    list_sites,
    load_scenario,
    parse_scenario,
)
from citysim_twin.scenario.sections import (
    DEFAULT_SIGNAL_COLUMNS,
    DEFAULT_TRAJECTORY_PATTERNS,
    FIT_FROM_DATA,
    LANES_FROM_FILE,
    LANES_INFERRED,
    SCENARIO_SECTIONS,
    SITE_KINDS,
    BuildSection,
    DataSection,
    FrameSection,
    GeoreferenceSection,
    LanesSection,
    ScaleSection,
    SignalFormat,
    SiteSection,
)

__all__ = [
    "DEFAULT_SIGNAL_COLUMNS",
    "DEFAULT_TRAJECTORY_PATTERNS",
    "FIT_FROM_DATA",
    "LANES_FROM_FILE",
    "LANES_INFERRED",
    "SITE_KINDS",
    "SCENARIO_SECTIONS",
    "BuildSection",
    "DataSection",
    "FrameSection",
    "GeoreferenceSection",
    "LanesSection",
    "ScaleSection",
    "Scenario",
    "SignalFormat",
    "SiteSection",
    "bundled_sites",
    "list_sites",
    "load_scenario",
    "parse_scenario",
]
