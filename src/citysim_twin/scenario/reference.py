"""The key-by-key reference of scenario files (``docs/scenario.md``), made from the dataclasses.

``tools/make_scenario_doc.py`` writes it; a test checks that the committed file is current.
"""

from __future__ import annotations

from citysim_twin.scenario.schema import markdown_table
from citysim_twin.scenario.sections import SCENARIO_SECTIONS

INTRO = """\
<!-- Generated from the dataclasses in src/citysim_twin/scenario/sections.py and
src/citysim_twin/synth/config.py by `python tools/make_scenario_doc.py`; do not edit by hand. -->
# Scenario files

A scenario (`scenarios/<site>.toml`, or any `.toml` given by path) is declarative data: what the
site is, where its files are, how its CitySim files are laid out, its approximate georeference
and the settings of each part (`[build]`, `[synthesize]`). `citysim-twin sites` lists the bundled
ones; a command takes a site name (`intersection_a`) or a path (`my_site.toml`).

## Rules

- **Paths** (`[lanes] file`, `[data] sample`, `[build] osm`, `[build] signal_log`) are relative to
  the folder of the scenario file (an absolute path is taken as is). A scenario copied elsewhere
  must bring its files along or use absolute paths. `[lanes] file` must exist when the scenario
  is loaded; the other paths are checked by the command that reads them.
- **Every key is checked** when the file is loaded: an unknown section or key, a value of the
  wrong type, a value out of range and a missing required key are errors that name the file, the
  section and the key, e.g. `my_site.toml: [frame] fps: expected a number > 0, got 0` or
  `[build] lane_widht: unknown key (known: ...)`. All problems of a file are reported together.
  Keys inside a section are written as dotted paths (`[synthesize] noise.dropped_row_rate`) and
  array elements by index (`[lanes] mainline[2]`).
- **Types.** A *number* may be written as an integer (`fps = 30`); `true`/`false` are never
  numbers. A *list* is a TOML array, a *table* a TOML table (inline `{ a = 1 }` or a
  `[section.key]` header). Keys marked **required** must be given; every other key has the
  default shown.
- `[synthesize]` is checked when a synthetic recording is made (`citysim-twin synthesize`), by
  `citysim_twin.synth.config`; the other sections when the scenario is loaded.

## Minimal scenario

```toml
[site]
paper_name = "My crossing"
repo_name = "MyCrossing"
kind = "intersection"

[frame]
width_px = 3840
height_px = 2160

[scale]
px_per_m = 20.0

[lanes]
file = "lanes/MyCrossingLanes.npy"   # next to this file: ./lanes/

[georeference]
origin_lat = 28.6
origin_lon = -81.2
```

## Sections
"""


def scenario_reference(owned: dict[str, type]) -> str:
    """The markdown reference of every section; ``owned`` gives the classes of the sections
    read by their owners (e.g. ``{"synthesize": SynthConfig}``)."""
    lines = [INTRO.rstrip("\n"), ""]
    for name, cls in SCENARIO_SECTIONS.items():
        section_cls = cls or owned.get(name)
        if section_cls is None:
            raise ValueError(f"no class documents the [{name}] section")
        lines += markdown_table(section_cls, name) + [""]
    return "\n".join(lines).rstrip("\n") + "\n"
