"""All twelve sites of the CitySim paper (and the release's two roundabouts) have scenario files;
the ones whose data the package does not ship need the user's recording (``requires_data``).

Recordings here are SYNTHETIC (tests/site_recording.py), written from the format description in
the folder layout of the CitySim release.
"""

from __future__ import annotations

import json
import shutil

import pytest
from site_recording import Place, write_site_recording

from citysim_twin import pipeline
from citysim_twin.cli import main
from citysim_twin.pipeline.info import infer_site
from citysim_twin.scenario import bundled_sites, list_sites, load_scenario

BUNDLED = ["expressway_a", "freeway_b", "freeway_c", "intersection_a", "intersection_b"]
PAPER = {  # the paper's site table: paper name, frame, kind
    "expressway_d": ("Expressway D", (3840, 2160), "freeway"),
    "intersection_c": ("Intersection C", (4096, 2160), "intersection"),
    "intersection_d": ("Intersection D", (3840, 2160), "intersection"),
    "intersection_e": ("Intersection E", (3840, 2160), "intersection"),
    "intersection_f": ("Intersection F", (3840, 2160), "intersection"),
    "intersection_g": ("Intersection G", (3840, 2160), "intersection"),
    "intersection_h": ("Intersection H", (3840, 2160), "intersection"),
    "roundabout_a": ("Roundabout A", (3840, 2160), "roundabout"),
    "roundabout_b": ("Roundabout B", (3840, 2160), "roundabout"),
}
KIND_OF_FIXTURE = {"freeway": "freeway", "intersection": "intersection",
                   "roundabout": "roundabout"}


def test_twelve_paper_sites_and_two_roundabouts():
    assert bundled_sites() == BUNDLED
    assert list_sites() == sorted(BUNDLED + list(PAPER))
    papers = {load_scenario(s).paper_name for s in list_sites()}
    assert {f"Intersection {c}" for c in "ABCDEFGH"} <= papers
    assert {"Expressway A", "Freeway B", "Freeway C", "Expressway D"} <= papers


@pytest.mark.parametrize("site", sorted(PAPER))
def test_a_user_data_site_states_what_is_public_and_labels_the_rest(site):
    s = load_scenario(site)
    paper, frame, kind = PAPER[site]
    assert s.requires_data and s.paper_name == paper and s.kind == kind
    assert s.frame_size_px == frame and s.fps == 30.0
    assert s.lanes_path is None and s.lanes_source == "inferred from tracks"
    assert s.sample_dir is None and not s.section("synthesize")
    assert s.georef.approximate and s.georef_note.startswith("APPROXIMATE")
    assert s.px_per_m is None and not s.px_per_m_known  # fitted from the user's data
    assert s.trajectory_patterns == ("*-[0-9][0-9].csv", "*-[0-9][0-9].csv.gz",
                                     "*-[0-9][0-9].parquet")


def test_sites_says_which_data_is_bundled(capsys):
    assert main(["sites", "--json"]) == 0
    listed = {s["name"]: s for s in json.loads(capsys.readouterr().out)}
    assert {n for n, s in listed.items() if s["data"] == "bundled"} == set(BUNDLED)
    assert {n for n, s in listed.items() if s["data"] == "user"} == set(PAPER)
    assert all(listed[n]["requires_data"] for n in PAPER)
    assert {n for n, s in listed.items() if s["synthetic_sample"]} == {"expressway_a",
                                                                       "intersection_a"}
    assert main(["sites"]) == 0
    text = capsys.readouterr().out
    assert "5 site(s) with bundled data; 9 need your recording" in text
    line = next(x for x in text.splitlines() if x.startswith("intersection_e"))
    assert "county@oviedo" in line and "yours" in line


def test_every_site_loads_through_the_listing_jobs():
    result = pipeline.sites()
    assert [s.name for s in result.scenarios] == list_sites()
    for s in result.report["sites"]:
        assert s["lanes_source"] in ("file", "inferred from tracks")


@pytest.mark.parametrize("command", [["info", "intersection_e"], ["info", "roundabout_a", "--json"]])
def test_without_data_a_user_data_site_is_a_clear_user_error(command, capsys):
    assert main(command) == 2
    err = capsys.readouterr().err
    assert "needs your recording" in err and "--data" in err and "Traceback" not in err


@pytest.fixture(scope="module")
def oviedo(tmp_path_factory):
    """A recording laid out as the release's county@oviedo folder (synthetic)."""
    root = tmp_path_factory.mktemp("cs") / "county@oviedo"
    write_site_recording(root, "intersection", name="IntersectionE", segments=1,
                         place=Place(lat=28.6700, lon=-81.2080, bearing_deg=-12.0,
                                     px_per_m=24.1))
    return root


def test_info_on_intersection_e_with_the_users_folder(oviedo, capsys):
    assert main(["info", "intersection_e", "--data", str(oviedo), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["recording"]
    assert rec["vehicles"] == 31 and rec["lanes_source"] == "inferred from tracks"
    assert rec["fitted_px_per_m"] == pytest.approx(24.1, rel=1e-5)
    assert rec["georeference"]["source"] == "fitted"
    # the folder's name tells the site: info PATH finds intersection_e
    assert infer_site(oviedo).name == "intersection_e"
    assert main(["info", str(oviedo)]) == 0
    assert "Intersection E" in capsys.readouterr().out


@pytest.mark.parametrize("site", ["expressway_d", "intersection_c", "roundabout_b"])
def test_info_works_on_each_kind_of_user_data_site(site, tmp_path, capsys):
    s = load_scenario(site)
    place = Place(frame=s.frame_size_px, px_per_m=22.0 if s.kind != "freeway" else 12.0)
    kind = KIND_OF_FIXTURE[s.kind]
    root, _ = write_site_recording(tmp_path / s.repo_name, kind, segments=1, place=place,
                                   name=s.repo_name, vehicles=12, seconds=40)
    assert main(["info", site, "--data", str(root), "--json"]) == 0
    rec = json.loads(capsys.readouterr().out)["recording"]
    assert rec["vehicles"] == 13 and rec["stats"]["flows_veh_per_h"]["total"] > 0


def test_the_users_lane_file_replaces_inference(oviedo, tmp_path, capsys):
    lanes = load_scenario("intersection_a").lanes_path
    assert lanes is not None
    shutil.copy(lanes, tmp_path / "MyLanes.npy")
    text = load_scenario("intersection_e").path.read_text(encoding="utf-8")
    text = text.replace('source = "inferred from tracks"', 'file = "MyLanes.npy"')
    (tmp_path / "intersection_e.toml").write_text(text, encoding="utf-8")
    s = load_scenario(tmp_path / "intersection_e.toml")
    assert s.lanes_source == "file" and s.lanes_path == (tmp_path / "MyLanes.npy").resolve()
    assert main(["info", str(s.path), "--data", str(oviedo), "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["site"]["lane_polygons"] == 47
    check = info["recording"]["lane_check"]
    assert check is not None and not check["ok"]  # Intersection A's polygons, another place
