"""Animated traffic: one box per vehicle, its own size, transforms sampled at the data rate.

The track table here is SYNTHETIC (made in the test: straight constant-speed drives)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from export_helpers import netgenerate_grid
from pxr import Usd, UsdGeom

from citysim_twin.export.pipeline import export_network
from citysim_twin.export.traffic import write_traffic_stage
from citysim_twin.export.validate import usd_validation_errors
from citysim_twin.geo import Georeference
from citysim_twin.scenario import load_scenario
from citysim_twin.tracks import conform

FPS = 30.0


def synthetic_tracks(n_vehicles=3, n_frames=90, segments=1) -> pd.DataFrame:
    rows = []
    for seg in range(segments):
        for v in range(n_vehicles):
            heading = 0.3 * v
            for f in range(n_frames):
                t = f / FPS
                rows.append(dict(t=t, frame=f + 5, segment=seg, car_id=v + 1,
                                 x=10 + 12.0 * t * math.cos(heading), y=-20 + 12.0 * t * math.sin(heading),
                                 heading=heading, speed=12.0, length=4.0 + v * 2.0, width=1.8 + 0.1 * v))
    df = conform(pd.DataFrame(rows))
    df.attrs.update(fps=FPS, synthetic=True, source="test: synthetic straight drives", site="intersection_a")
    return df


@pytest.fixture(scope="module")
def georef() -> Georeference:
    return load_scenario("intersection_a").georef.with_net_offset((100.0, 200.0))


def test_boxes_follow_the_tracks_at_the_data_rate(tmp_path, georef):
    tracks = synthetic_tracks(segments=2)
    path = tmp_path / "traffic.usda"
    counts = write_traffic_stage(tracks, georef, path, "", {"proj4": georef.proj4})
    assert counts == {"vehicles": 6, "samples": len(tracks), "fps": FPS}
    stage = Usd.Stage.Open(str(path))
    assert stage.GetTimeCodesPerSecond() == FPS
    assert usd_validation_errors(stage) == []
    prims = stage.GetPrimAtPath("/World/Traffic").GetChildren()
    assert len(prims) == 6
    for prim in prims:
        tid = prim.GetAttribute("citysim:trackId").Get()
        sub = tracks[tracks["track_id"] == tid]
        xf = UsdGeom.Xformable(prim)
        translate = prim.GetAttribute("xformOp:translate")
        assert len(translate.GetTimeSamples()) == len(sub)  # one sample per frame, no resampling
        row = sub.iloc[len(sub) // 2]
        code = translate.GetTimeSamples()[len(sub) // 2]
        e, n = georef.site_to_local(row["x"], row["y"])
        pos = np.asarray(translate.Get(code))
        assert pos[:2] == pytest.approx([float(e), float(n)], abs=1e-6)
        yaw = prim.GetAttribute("xformOp:rotateZ").Get(code)
        assert math.radians(yaw) == pytest.approx(row["heading"] + georef.rotation_rad, abs=1e-5)
        scale = prim.GetAttribute("xformOp:scale").Get()
        assert scale[0] == pytest.approx(row["length"]) and scale[1] == pytest.approx(row["width"])
        # box corners in the world = the canonical footprint of the vehicle
        m = xf.ComputeLocalToWorldTransform(code)
        corner = m.Transform((0.5, 0.5, 0.0))
        hd = row["heading"] + georef.rotation_rad
        ex = e + 0.5 * row["length"] * math.cos(hd) - 0.5 * row["width"] * math.sin(hd)
        assert corner[0] == pytest.approx(float(ex), abs=1e-3)
        vis = UsdGeom.Imageable(prim).GetVisibilityAttr()
        assert vis.Get(min(translate.GetTimeSamples()) - 1) == "invisible"
    # segment 1 plays after segment 0 on one clock
    codes = [p.GetAttribute("xformOp:translate").GetTimeSamples() for p in prims]
    starts = sorted({c[0] for c in codes})
    assert len(starts) == 2 and starts[1] - starts[0] == 90


def test_traffic_layer_over_the_base_map(tmp_path, georef):
    net = netgenerate_grid(tmp_path / "grid.net.xml", 3)
    result = export_network(net, tmp_path / "out", "grid", georef=georef, formats=("usd",),
                            tracks=synthetic_tracks())
    assert result.report["validation_errors"] == 0
    stage = Usd.Stage.Open(str(result.files["traffic"][0]))
    assert stage.GetPrimAtPath("/World/Map/Lanes").IsValid()  # base map sublayered
    assert stage.GetPrimAtPath("/World/Traffic").GetAttribute("citysim:synthetic").Get() is True
    assert len(stage.GetPrimAtPath("/World/Traffic").GetChildren()) == 3


def test_data_rate_without_metadata_comes_from_the_clock(tmp_path, georef):
    tracks = synthetic_tracks(n_vehicles=1, n_frames=20)
    tracks["t"] = (tracks["frame"] - 5) / 10.0  # a 10 Hz simulation output, attrs cleared
    tracks.attrs = {}
    write_traffic_stage(tracks, georef, tmp_path / "t.usdc", "", {"proj4": georef.proj4})
    assert Usd.Stage.Open(str(tmp_path / "t.usdc")).GetTimeCodesPerSecond() == 10.0
