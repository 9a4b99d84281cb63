"""Typed scenario sections: every key checked, problems named by file, section and key."""

from __future__ import annotations

import runpy
import shutil
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path

import pytest

from citysim_twin.cli import main
from citysim_twin.errors import ScenarioError, UserInputError
from citysim_twin.scenario import (
    SCENARIO_SECTIONS,
    BuildSection,
    list_sites,
    load_scenario,
)
from citysim_twin.scenario.schema import POSITIVE, Problems, read_table, setting
from citysim_twin.synth.config import load_synth_config

ROOT = Path(__file__).resolve().parents[1]

MINIMAL = """\
[site]
paper_name = "My crossing"
repo_name = "MyCrossing"
kind = "intersection"

[frame]
width_px = 3840
height_px = 2160

[scale]
px_per_m = 20.0

[georeference]
origin_lat = 28.6
origin_lon = -81.2
"""

# one valid key per section, so a section can be written with a typo next to it
SECTION_BODY = {
    "site": 'paper_name = "P"\nrepo_name = "R"\nkind = "freeway"',
    "data": 'trajectory_patterns = ["*.csv"]',
    "frame": "width_px = 100\nheight_px = 50",
    "scale": "px_per_m = 10",
    "lanes": "count = 3",
    "signals": 'layout = "columns"',
    "georeference": "origin_lat = 1.0\norigin_lon = 2.0",
    "build": 'rights = "permissive"',
}


def write(tmp_path: Path, text: str, name: str = "site.toml") -> Path:
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def with_section(section: str, extra: str) -> str:
    """A valid scenario whose ``[section]`` gets the line ``extra`` (replacing a key it sets)."""
    names = ["site", "frame", "scale", "georeference"] + ([section] if section not in
                                                          ("site", "frame", "scale", "georeference") else [])
    out = []
    for name in names:
        rows = {row.split(" = ")[0]: row for row in SECTION_BODY[name].splitlines()}
        if name == section and extra:
            rows[extra.split(" = ")[0]] = extra
        out.append(f"[{name}]\n" + "\n".join(rows.values()) + "\n")
    return "\n".join(out)


def problems_of(path: Path) -> str:
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    return str(err.value)


@pytest.mark.parametrize("section", list(SECTION_BODY))
def test_an_unknown_key_in_any_section_is_an_error_naming_file_section_and_key(tmp_path, section):
    path = write(tmp_path, with_section(section, "lane_widht = 3"))
    text = problems_of(path)
    assert text.startswith(f"{path}: [{section}] lane_widht: unknown key (known: ")
    assert "\n" not in text  # one problem: one line


def test_the_valid_section_bodies_load(tmp_path):
    for section in SECTION_BODY:
        scenario = load_scenario(write(tmp_path, with_section(section, "")))
        assert scenario.section(section) == tomllib.loads(SECTION_BODY[section]), section


def test_an_unknown_section_is_an_error(tmp_path):
    text = problems_of(write(tmp_path, MINIMAL + "\n[buidl]\nosm = 'x.osm'\n"))
    assert "[buidl] unknown section (known: site, data, frame" in text


@pytest.mark.parametrize(("section", "line", "message"), [
    ("frame", "fps = 0", "[frame] fps: expected a number > 0, got 0"),
    ("frame", "fps = -30", "[frame] fps: expected a number > 0, got -30"),
    ("frame", "fps = true", "[frame] fps: expected a number > 0, got true"),
    ("frame", 'fps = "30"', '[frame] fps: expected a number > 0, got "30"'),
    ("site", 'kind = "river"', '[site] kind: expected one of "intersection", "freeway", "roundabout", got "river"'),
    ("site", "signalized = 1", "[site] signalized: expected true or false, got 1"),
    ("scale", 'px_per_m = "fit"', '[scale] px_per_m: expected a number > 0 or "fit from data"'),
    ("scale", "px_per_m = 0", "[scale] px_per_m: expected a number > 0, got 0"),
    ("georeference", "origin_lat = 95", "[georeference] origin_lat: expected a number in [-90, 90], got 95"),
    ("georeference", "origin_lon = -181", "[georeference] origin_lon: expected a number in [-180, 180]"),
    ("georeference", "anchor_px = [1, 2, 3]", "[georeference] anchor_px: expected a list of 2 numbers"),
    ("lanes", "mainline = [1, -2]", "[lanes] mainline[1]: expected an integer >= 0, got -2"),
    ("lanes", "approach = [5, 2]", "[lanes] approach: expected [first, last] with first <= last"),
    ("lanes", "count = 2.5", "[lanes] count: expected an integer > 0, got 2.5"),
    ("data", 'folder_names = "A"', '[data] folder_names: expected a list of strings, got "A"'),
    ("signals", 'layout = "rows"', '[signals] layout: expected one of "columns", "string"'),
    ("signals", 'states = { r = "red" }', '[signals] states.r: expected a string one of'),
    ("signals", 'columns = ["A"]', "[signals] columns: expected as many columns as movements (8), got 1"),
    ("build", 'rights = "always"', '[build] rights: expected one of "permissive", "with_through"'),
    ("build", "carriageway_gap_m = 0", "[build] carriageway_gap_m: expected a number > 0, got 0"),
    ("build", "refine = 0", "[build] refine: expected true or false, got 0"),
    ("build", 'signal_links = { NBL = [1, "a"] }', '[build] signal_links.NBL[1]: expected an integer >= 0'),
    ("build", 'lane_roles = { x = "ramp" }', "[build] lane_roles.x: the key must be a polygon index"),
    ("build", 'netconvert_options = ["--a", 35]', "[build] netconvert_options[1]: expected a string, got 35"),
])
def test_wrong_types_and_values_out_of_range_are_refused(tmp_path, section, line, message):
    path = write(tmp_path, with_section(section, line))
    text = problems_of(path)
    assert text.startswith(str(path)) and message in text


def test_missing_required_keys_and_sections_are_named(tmp_path):
    text = problems_of(write(tmp_path, '[site]\nkind = "freeway"\n'))
    assert "[site] paper_name: required key missing (expected a string)" in text
    assert "[site] repo_name: required key missing" in text
    assert "[frame] width_px: required key missing (expected an integer > 0)" in text
    assert "[georeference] origin_lat: required key missing" in text
    assert "[scale] estimate_px_per_m: a number px_per_m or an estimate_px_per_m is needed" in text


def test_every_problem_of_a_file_is_reported_at_once(tmp_path):
    body = MINIMAL.replace("height_px = 2160", "height_px = 2160\nfps = 0").replace(
        "origin_lat = 28.6", "origin_lat = 128.6") + '\n[build]\nlane_widht = 3\nrights = "x"\n'
    path = write(tmp_path, body)
    text = problems_of(path)
    assert text.splitlines()[0] == f"{path}: invalid scenario, 4 problems:"
    for part in ("[frame] fps", "[georeference] origin_lat", "[build] lane_widht", "[build] rights"):
        assert part in text


def test_a_missing_lane_file_is_named_with_its_resolved_path(tmp_path):
    path = write(tmp_path, MINIMAL + '\n[lanes]\nfile = "lanes/none.npy"\n')
    text = problems_of(path)
    assert f"[lanes] file: 'lanes/none.npy' not found (resolved to {tmp_path / 'lanes' / 'none.npy'})" in text


@pytest.mark.parametrize("site", list_sites())
def test_the_bundled_scenarios_load_and_the_typed_sections_agree(site):
    s = load_scenario(site)
    assert s.frame.fps == s.fps and (s.frame.width_px, s.frame.height_px) == s.frame_size_px
    assert s.site.name == s.name and s.site.kind == s.kind and s.data.folder_names == s.folder_names
    if s.requires_data:  # no public lane polygons: lanes inferred from the user's tracks
        assert s.lanes.file is None and s.lanes_source == "inferred from tracks"
    else:
        assert s.lanes.file is not None and s.lanes_path == s.resolve(s.lanes.file)
    assert s.georeference.origin_lat == s.georef.origin_lat
    assert set(s.raw) <= set(SCENARIO_SECTIONS)
    assert s.section("build") == s.raw.get("build", {})  # raw tables stay as parsed (build hashes)
    build = s.section("build")
    for key, value in build.items():
        typed = getattr(s.build, key)
        assert typed == (tuple(value) if isinstance(value, list) else value)


def test_a_minimal_user_scenario_round_trips_with_paths_relative_to_the_file(tmp_path, monkeypatch):
    folder = tmp_path / "my_site"
    (folder / "lanes").mkdir(parents=True)
    lanes = load_scenario("intersection_b").lanes_path
    assert lanes is not None
    shutil.copy(lanes, folder / "lanes" / "MyCrossingLanes.npy")
    path = write(folder, MINIMAL + '\n[lanes]\nfile = "lanes/MyCrossingLanes.npy"\n\n[data]\n'
                 'sample = "samples/mine"\n\n[build]\nosm = "../osm/mine.osm"\n', "my_crossing.toml")
    monkeypatch.chdir(tmp_path)  # paths follow the file, not the working folder
    s = load_scenario(Path("my_site") / "my_crossing.toml")
    assert s.path == path.resolve()
    assert s.lanes_path == (folder / "lanes" / "MyCrossingLanes.npy").resolve()
    assert s.sample_dir == (folder / "samples" / "mine").resolve()
    assert s.resolve(s.build.osm or "") == (tmp_path / "osm" / "mine.osm").resolve()
    # the documented defaults
    assert s.name == "my_crossing" and s.fps == 30.0 and isinstance(s.fps, float)
    assert s.folder_names == ("MyCrossing",) and s.trajectory_patterns == (
        "*-[0-9][0-9].csv", "*-[0-9][0-9].csv.gz", "*-[0-9][0-9].parquet")
    assert s.signal_format is None and not s.signalized and s.px_per_m == 20.0
    assert s.georeference.anchor_px == (1920.0, 1080.0) and s.georef.approximate
    assert replace(s.build, osm=None) == BuildSection() and s.build.rights == "permissive"
    lon, lat = s.georef.site_to_wgs84(*s.georef.px_to_site(1920.0, 1080.0))
    assert lat == pytest.approx(28.6, abs=1e-9) and lon == pytest.approx(-81.2, abs=1e-9)


def test_synthesize_section_typos_are_errors_naming_the_key(tmp_path):
    src = load_scenario("intersection_a").path
    text = src.read_text(encoding="utf-8").replace('file = "../networks', f'file = "{src.parent}/../networks')
    text = text.replace("warmup_s = 150", "warmup = 150").replace(
        "dropped_row_rate = 0.002", "dropped_row_rate = 0.7").replace("\nminutes = 10 ", "\nminutes = 0 ")
    path = write(tmp_path, text, "intersection_a.toml")
    with pytest.raises(UserInputError) as err:
        load_synth_config(load_scenario(path))
    message = str(err.value)
    assert message.startswith(f"{path}: invalid synthesize section, 3 problems:")
    assert "[synthesize] warmup: unknown key (known: seed, minutes, warmup_s," in message
    assert "[synthesize] noise.dropped_row_rate: expected a number >= 0 and < 0.5, got 0.7" in message
    assert "[synthesize] minutes: expected a number > 0, got 0" in message


def test_the_cli_exits_2_naming_file_section_and_key(tmp_path, capsys):
    path = write(tmp_path, MINIMAL.replace("height_px = 2160", "height_px = 2160\nfps = 0"))
    assert main(["info", str(path)]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "[frame] fps: expected a number > 0, got 0" in err and path.name in err


def test_the_schema_reader_converts_and_checks_a_small_dataclass():
    @dataclass(frozen=True, kw_only=True)
    class Part:
        size_m: float = setting(doc="size", unit="m", check=POSITIVE)
        tags: tuple[str, ...] = setting((), doc="tags")
        shares: dict[str, float] = setting({}, doc="shares", keys=(("a", "b"),))

    problems = Problems("part.toml")
    part = read_table(Part, {"size_m": 2, "tags": ["x"], "shares": {"a": 1}}, "part", problems)
    assert part == Part(size_m=2.0, tags=("x",), shares={"a": 1.0}) and not problems
    assert isinstance(part.size_m, float) and isinstance(part.shares["a"], float)
    assert read_table(Part, {"shares": {"c": 1}}, "part", problems) is None
    assert problems.lines == ["[part] size_m: required key missing (expected a number > 0)",
                              "[part] shares.c: unknown key (known: a, b)"]
    with pytest.raises(ScenarioError, match="^part.toml: invalid scenario, 2 problems"):
        problems.raise_if_any()


def test_the_reference_doc_is_current():
    tool = runpy.run_path(str(ROOT / "tools" / "make_scenario_doc.py"))
    assert (ROOT / "docs" / "scenario.md").read_text(encoding="utf-8") == tool["render"](), (
        "docs/scenario.md is out of date: run python tools/make_scenario_doc.py")


def test_the_minimal_scenario_of_the_doc_loads(tmp_path):
    doc = (ROOT / "docs" / "scenario.md").read_text(encoding="utf-8")
    example = doc.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "lanes").mkdir()
    lanes = load_scenario("intersection_b").lanes_path
    assert lanes is not None
    shutil.copy(lanes, tmp_path / "lanes" / "MyCrossingLanes.npy")
    s = load_scenario(write(tmp_path, example, "my_crossing.toml"))
    assert s.kind == "intersection" and s.lanes_path == (tmp_path / "lanes" / "MyCrossingLanes.npy")
