"""Scenario registry, georeference anchors and the `sites` command (lead-owned core)."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from citysim_twin.cli import main
from citysim_twin.errors import ScenarioError
from citysim_twin.geo import fit_similarity
from citysim_twin.scenario import bundled_sites, list_sites, load_scenario

SITES = ["expressway_a", "freeway_b", "freeway_c", "intersection_a", "intersection_b"]


USER_DATA_SITES = ["expressway_d", "intersection_c", "intersection_d", "intersection_e",
                   "intersection_f", "intersection_g", "intersection_h", "roundabout_a",
                   "roundabout_b"]


def test_five_sites_are_bundled():
    assert bundled_sites() == SITES
    assert list_sites() == sorted(SITES + USER_DATA_SITES)  # the others need the user's data


@pytest.mark.parametrize("site", SITES)
def test_every_scenario_loads_with_lanes_and_approximate_georeference(site):
    s = load_scenario(site)
    assert s.lanes_path is not None and s.lanes_path.is_file()
    assert s.georef.approximate
    assert "APPROXIMATE" in s.georef_note
    assert s.fps == 30


def test_intersection_a_anchor_maps_to_the_published_junction_centre():
    g = load_scenario("intersection_a").georef
    lon, lat = g.site_to_wgs84(*g.px_to_site(1950.0, 1150.0))
    assert lat == pytest.approx(28.59778, abs=1e-9)
    assert lon == pytest.approx(-81.20777, abs=1e-9)
    # image +X is north: 234 px (= 10 m at 23.4 px/m) along +X raises the latitude by ~10 m
    lon2, lat2 = g.site_to_wgs84(*g.px_to_site(1950.0 + 234.0, 1150.0))
    e, n = g.wgs84_to_local(lon2, lat2)
    assert e == pytest.approx(0.0, abs=1e-6) and n == pytest.approx(10.0, abs=1e-6)
    assert g.site_heading_to_bearing(0.0) == pytest.approx(0.0)


def test_similarity_fit_recovers_a_known_transform():
    rng = np.random.default_rng(1)
    src = rng.uniform(-100, 100, (50, 2))
    theta, s, t = 0.7, 1.02, np.array([12.0, -3.0])
    R = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    dst = s * src @ R.T + t
    s2, th2, t2 = fit_similarity(src, dst)
    assert s2 == pytest.approx(s, rel=1e-12) and th2 == pytest.approx(theta, abs=1e-12)
    assert np.allclose(t2, t, atol=1e-9)


def test_fitted_georeference_reports_residuals():
    g = load_scenario("intersection_a").georef
    x, y = np.meshgrid(np.linspace(0, 160, 5), np.linspace(-90, 0, 5))
    lon, lat = g.site_to_wgs84(x.ravel() + 0.5, y.ravel() - 0.25)  # truth shifted by a known offset
    fitted = g.fitted_to_wgs84(x.ravel(), y.ravel(), lon, lat)
    assert not fitted.approximate and fitted.fit.rms_m < 1e-3
    lon2, lat2 = fitted.site_to_wgs84(10.0, -20.0)
    e, n = g.wgs84_to_local(lon2, lat2)
    e0, n0 = g.site_to_local(10.5, -20.25)
    assert math.hypot(e - e0, n - n0) < 1e-3


def test_unknown_site_names_the_known_ones():
    with pytest.raises(ScenarioError, match="intersection_a"):
        load_scenario("no_such_site")


def test_bad_scenario_file_lists_every_problem(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[site]\nkind = "river"\n[frame]\nwidth_px = "wide"\n')
    with pytest.raises(ScenarioError) as err:
        load_scenario(bad)
    text = str(err.value)
    assert "[site] paper_name: required key missing" in text and "kind" in text and "width_px" in text


@pytest.mark.parametrize("entry", [["citysim-twin"], [sys.executable, "-m", "citysim_twin"]])
def test_sites_command_lists_the_five_sites(entry):
    out = subprocess.run(entry + ["sites", "--json"], capture_output=True, text=True, check=True)
    listed = json.loads(out.stdout)
    assert [s["name"] for s in listed if s["data"] == "bundled"] == SITES
    assert [s["name"] for s in listed if s["requires_data"]] == USER_DATA_SITES


def test_user_errors_exit_2_with_the_message_verbatim(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[site]\nkind = "river"\n')
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "[site] kind" in err and "Traceback" not in err
