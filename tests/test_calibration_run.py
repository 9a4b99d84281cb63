"""End to end: calibrate() on SYNTHETIC SUMO platoons — outputs, resume, determinism, Dask."""

from __future__ import annotations

import json
import subprocess
import xml.etree.ElementTree as ET

import pytest

from citysim_twin.calibration.fit import DESettings
from citysim_twin.calibration.pair_sim import pair_network
from citysim_twin.calibration.run import CalibrationConfig, calibrate
from citysim_twin.calibration.synthetic import as_truth, make_platoons
from citysim_twin.scenario import load_scenario
from citysim_twin.sumo.session import sumo_binary

SETTINGS = DESettings(popsize=6, maxiter=25)
N_PAIRS = 15


@pytest.fixture(scope="module")
def platoons():
    tracks, truth = make_platoons(3, 5, 30.0, seed=21, noise_m=0.1, truck_share=0.3)
    return tracks, as_truth(truth)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("intersection_a")


def _config(**kw):
    return CalibrationConfig(settings=SETTINGS, chunk_size=5, n_boot=50, n_plots=1,
                             min_class_pairs=3, **kw)


def _run(scenario, platoons, out, **kw):
    tracks, truth = platoons
    return calibrate(scenario, kw.pop("config", _config()), out_dir=out, tracks=tracks,
                     truth=truth, workers=2, **kw)


@pytest.fixture(scope="module")
def full_run(tmp_path_factory, scenario, platoons):
    out = tmp_path_factory.mktemp("full")
    return out, _run(scenario, platoons, out)


def test_outputs_report_and_vtypes(full_run):
    tmp_path, report = full_run
    site = tmp_path / "intersection_a"
    on_disk = json.loads((site / "calibration_report.json").read_text())
    for key in ("model", "pairs_used", "params", "nrmse_train", "nrmse_val", "seconds"):
        assert key in on_disk
    assert on_disk["model"] == "idm"
    assert on_disk["pairs_train"] + on_disk["pairs_validation"] == N_PAIRS
    assert 0 < on_disk["pairs_used"] <= on_disk["pairs_train"]
    assert on_disk["pair_extraction"]["pairs"] == N_PAIRS
    car = on_disk["params"]["car"]
    for name in ("accel", "decel", "tau", "minGap", "maxSpeed"):
        est = car[name]
        assert est["ci95"][0] <= est["value"] <= est["ci95"][1] and est["std_error"] >= 0
    gt = report["ground_truth"]
    tau = gt["classes"]["car"]["params"]["tau"]
    assert tau["rel_error_vs_followers"] == pytest.approx(0, abs=0.1)
    assert gt["nrmse_val_ratio_to_true_class_params"] < 1.1
    assert report["sumo_confirmation"]["max_abs_objective_difference"] < 1e-9
    joint = report["joint_fits"]["car"]  # one parameter set fitted to all car pairs at once
    assert set(joint["params"]) == set(car) and joint["objective_train"] < 0.5
    root = ET.parse(site / "intersection_a.vtypes.add.xml").getroot()
    types = {t.get("id"): t.attrib for t in root.iter("vType")}
    assert {"car", "suv", "truck", "bus", "passenger"} <= set(types)
    assert types["car"]["carFollowModel"] == "IDM" and types["truck"]["vClass"] == "truck"
    assert float(types["car"]["tau"]) == pytest.approx(car["tau"]["value"], rel=1e-3)
    assert (site / "calibration_plots" / "pair_00.png").stat().st_size > 1000
    # SUMO itself loads the vTypes (what replay --mode model --vtypes does)
    net = pair_network(2, 1000.0)
    done = subprocess.run([sumo_binary(), "-n", str(net), "-a",
                           str(site / "intersection_a.vtypes.add.xml"), "--end", "1"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert not (site / ".checkpoint").exists()  # removed after success


def test_interrupted_run_resumes_from_the_checkpoint(tmp_path, scenario, platoons, full_run):
    full = full_run[0]

    def stop(_n):
        raise RuntimeError("interrupted for the test")

    part = tmp_path / "part"
    with pytest.raises(RuntimeError, match="interrupted"):
        _run(scenario, platoons, part, on_chunk=stop)
    assert not (part / "intersection_a" / "calibration_report.json").exists()
    resumed = _run(scenario, platoons, part)
    assert resumed["pairs_from_checkpoint"] == 5  # one chunk survived the interruption
    a = json.loads((full / "intersection_a" / "calibration_report.json").read_text())
    assert resumed["params"] == a["params"]
    for name in ("intersection_a.vtypes.add.xml", "calibration_pairs.csv"):
        assert (full / "intersection_a" / name).read_bytes() == \
            (part / "intersection_a" / name).read_bytes()


@pytest.mark.slow
def test_dask_cluster_gives_the_local_pool_result(tmp_path, scenario, platoons, full_run):
    distributed = pytest.importorskip("distributed")
    local_dir, local = full_run
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        dask = _run(scenario, platoons, tmp_path / "dask", scheduler=cluster.scheduler_address)
    assert dask["executor"].startswith("Dask") and local["executor"].startswith("local")
    assert dask["params"] == local["params"]
    assert dask["nrmse_val"] == local["nrmse_val"]
    assert (tmp_path / "dask" / "intersection_a" / "calibration_pairs.csv").read_bytes() == \
        (local_dir / "intersection_a" / "calibration_pairs.csv").read_bytes()
