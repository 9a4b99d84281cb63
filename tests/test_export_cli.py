"""``citysim-twin export`` from the command line: outputs, formats, and bad input (exit 2)."""

from __future__ import annotations

import json

import pandas as pd
import pytest
from export_helpers import (
    PASADENA_CENTRE,
    PASADENA_OSM,
    netconvert_osm,
    netgenerate_grid,
)

from citysim_twin.cli import main
from citysim_twin.errors import UserInputError
from citysim_twin.export.pipeline import export_network
from citysim_twin.scenario import load_scenario


def _err(capsys) -> str:
    """stderr with all whitespace removed (the console wraps long lines anywhere)."""
    return "".join(capsys.readouterr().err.split())


@pytest.fixture(scope="module")
def small_osm_net(tmp_path_factory):
    from export_helpers import DATA

    out = tmp_path_factory.mktemp("tempe") / "tempe.net.xml"
    return netconvert_osm(DATA / "osm2streets_tempe_split.osm", out, 33.4255, -111.94)


def test_cli_writes_the_requested_formats(small_osm_net, tmp_path, capsys):
    code = main(["-q", "export", "tempe", "--net", str(small_osm_net), "--out", str(tmp_path),
                 "--format", "usd", "--format", "gltf", "--json"])
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["validation_errors"] == 0
    names = sorted(p.name for p in (tmp_path / "tempe").iterdir())
    assert names == ["export_report.json", "tempe.glb", "tempe.usdc"]


def test_cli_usda_and_buildings(tmp_path, capsys):
    net = netconvert_osm(PASADENA_OSM, tmp_path / "p.net.xml", *PASADENA_CENTRE)
    code = main(["-q", "export", "pasadena", "--net", str(net), "--osm", str(PASADENA_OSM),
                 "--out", str(tmp_path / "o"), "--format", "usda"])
    assert code == 0
    text = (tmp_path / "o" / "pasadena" / "pasadena.usda").read_text()
    assert 'string osm:id = "way/' in text and "CesiumGeoreferencePrim" in text


def test_cli_bad_inputs_exit_2_without_outputs(tmp_path, capsys):
    missing = tmp_path / "nope.net.xml"
    assert main(["export", "x", "--net", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert "nope.net.xml" in _err(capsys)
    grid = netgenerate_grid(tmp_path / "g.net.xml", 2)
    assert main(["export", "mygrid", "--net", str(grid), "--out", str(tmp_path / "o")]) == 2
    assert "nolocaltmercprojection" in _err(capsys)
    assert main(["export", "no_such_site", "--out", str(tmp_path / "o")]) == 2
    assert not any((tmp_path / "o").rglob("*.usd*"))


def test_failed_export_leaves_nothing_behind(small_osm_net, tmp_path):
    bad = pd.DataFrame({"frame": [1], "x": [0.0]})
    with pytest.raises(UserInputError, match="lack column"):
        export_network(small_osm_net, tmp_path, "t", formats=("usd",), tracks=bad)
    assert list(tmp_path.iterdir()) == []


def test_grid_without_projection_exports_in_the_site_frame(tmp_path):
    grid = netgenerate_grid(tmp_path / "g.net.xml", 3)
    georef = load_scenario("intersection_a").georef
    r = export_network(grid, tmp_path / "o", "g", georef=georef, formats=("usd",))
    assert r.report["validation_errors"] == 0


def test_buildings_follow_the_osm_the_net_was_built_from(tmp_path, capsys):
    from citysim_twin.network import build_osm_extract

    build_osm_extract(PASADENA_OSM, "pasadena", tmp_path / "net")
    net = tmp_path / "net" / "pasadena.net.xml"
    assert main(["-q", "export", "pasadena", "--net", str(net), "--out", str(tmp_path / "o"),
                 "--format", "usd", "--json"]) == 0
    from pxr import Usd

    stage = Usd.Stage.Open(str(tmp_path / "o" / "pasadena" / "pasadena.usdc"))
    assert len(stage.GetPrimAtPath("/World/Map/Buildings").GetChildren()) >= 100


def test_corrupt_net_and_osm_are_user_errors(small_osm_net, tmp_path, capsys):
    bad_net = tmp_path / "bad.net.xml"
    bad_net.write_text("<net><location netOffset='0,0' projParameter='!'/><edge id='e' ")
    assert main(["export", "x", "--net", str(bad_net), "--out", str(tmp_path / "o")]) == 2
    assert "bad.net.xml" in _err(capsys)
    bad_osm = tmp_path / "bad.osm"
    bad_osm.write_text("<osm><node id='1' lat='1' lon=")
    assert main(["export", "tempe", "--net", str(small_osm_net), "--osm", str(bad_osm),
                 "--out", str(tmp_path / "o")]) == 2
    assert "bad.osm" in _err(capsys)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").rglob("*.usd*"))
