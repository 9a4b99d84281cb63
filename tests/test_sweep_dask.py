"""``sweep`` end to end on the bundled SYNTHETIC intersection_a sample: the same table in this
process and on a real two-worker Dask LocalCluster, resume after an interruption, bad specs
before any run, and retry / failure handling when a worker really dies."""

from __future__ import annotations

import json
import logging
import os
import sys
from pathlib import Path

import cloudpickle
import dask
import pandas as pd
import pytest
from distributed import LocalCluster

from citysim_twin.cli import main
from citysim_twin.paths import scenarios_dir
from citysim_twin.pipeline import SweepJob, sweep
from citysim_twin.sweep.run import RunTask
from citysim_twin.sweep.runner import LOCAL_CLUSTER_CONFIG, TABLE, Executor, run_tasks

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import tests/

DATA = scenarios_dir() / "samples" / "intersection_a"
SPEC = """
[sweep]
name = "tiny"
duration_s = 12
seeds = [1, 2]

[[factors.signal.levels]]
name = "recorded"

[[factors.signal.levels]]
name = "red_plus_3s"
clearance_extra_s = { ALL = 3.0 }

[[factors.demand.levels]]
name = "x1.5"
scale = { ALL = 1.5 }
shift_max_s = 5.0
"""


@pytest.fixture(scope="module")
def spec_file(tmp_path_factory) -> Path:
    p = tmp_path_factory.mktemp("spec") / "tiny.toml"
    p.write_text(SPEC, encoding="utf-8")
    return p


@pytest.mark.slow
def test_serial_and_dask_tables_are_identical_and_resume(tmp_path, spec_file):
    local = sweep(SweepJob("intersection_a", spec_file, out=tmp_path / "a", data=DATA,
                           executor="serial"))
    table = local.table
    assert len(table) == 4 and (table["status"] == "ok").all()
    assert list(table["run_id"]) == [0, 1, 2, 3]
    assert table["run_hash"].is_unique
    # the demand factor duplicates ~half the vehicles; both seeds differ
    assert (table["demand_copies"] > 0).all()
    assert table["travel_time_mean_s"].iloc[0] != table["travel_time_mean_s"].iloc[1]
    assert (table["vehicles_completed"] > 0).all()
    assert table["delay_mean_s"].notna().all() and (table["travel_time_mean_s"] > 0).all()
    # 3 s more red after every yellow: longer travel times at the same seed
    assert (table["travel_time_mean_s"].iloc[2:].to_numpy()
            > table["travel_time_mean_s"].iloc[:2].to_numpy()).all()
    on_disk = pd.read_parquet(tmp_path / "a" / "intersection_a" / TABLE)
    pd.testing.assert_frame_equal(on_disk, table)
    environ = dict(os.environ)
    dask = sweep(SweepJob("intersection_a", spec_file, out=tmp_path / "b", data=DATA,
                          workers=2))
    # the nanny's worker settings (MALLOC_TRIM_THRESHOLD_, thread limits) do not stay behind
    assert dict(os.environ) == environ
    assert dask.sweep is not None and "LocalCluster (2 worker" in dask.sweep.executor
    assert len(dask.report["execution"]["peak_rss_mb_per_worker"]) == 2
    pd.testing.assert_frame_equal(dask.table, table)
    report = json.loads((tmp_path / "b" / "intersection_a" / "sweep_report.json").read_text())
    eff = report["effects"]["signal"]
    assert eff["baseline"] == "recorded"
    m = eff["levels"]["red_plus_3s"]["metrics"]["conflicts_ttc_box_1.5"]
    assert m["n"] == 2 and "vs_baseline" in m
    assert 0 < report["observed"]["columns"]["vehicles_demand"] <= 42
    html = (tmp_path / "b" / "intersection_a" / "sweep_report.html").read_text()
    assert "sweep_plots/sweep_signal.png" in html
    assert (tmp_path / "b" / "intersection_a" / "sweep_plots" / "sweep_signal.png").is_file()
    # interrupted: two finished rows survive; the rerun runs only the other two
    path = tmp_path / "a" / "intersection_a" / TABLE
    table.iloc[[0, 3]].to_parquet(path, index=False)
    again = sweep(SweepJob("intersection_a", spec_file, out=tmp_path / "a", data=DATA,
                           executor="serial"))
    assert again.sweep is not None and (again.sweep.resumed, again.sweep.ran) == (2, 2)
    pd.testing.assert_frame_equal(again.table, table)


def test_bad_specs_fail_before_any_run(tmp_path, capsys):
    bad_vt = tmp_path / "broken.vtypes.add.xml"
    bad_vt.write_text("<additional><vType id='car'", encoding="utf-8")
    spec = tmp_path / "bad.toml"
    spec.write_text(f"""
[[factors.vtypes.levels]]
name = "defaults"
[[factors.vtypes.levels]]
name = "broken"
source = "calibrated"
file = "{bad_vt.name}"
""", encoding="utf-8")
    args = ["sweep", "intersection_a", "--spec", str(spec), "--data", str(DATA), "--out",
            str(tmp_path / "o")]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "broken.vtypes.add.xml" in err and "factors.vtypes.levels[1].file" in err
    assert not (tmp_path / "o" / "intersection_a" / TABLE).exists()
    spec.write_text("[factors.weather]\nlevels = [{name = 'rain'}]\n", encoding="utf-8")
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "factors.weather" in err and "unknown factor" in err
    assert main(args[:3] + ["nope.toml"]) == 2
    assert main(args + ["--scheduler", "tcp://host"]) == 2
    assert "--scheduler" in capsys.readouterr().err


def flaky_run(task: RunTask) -> dict:
    """A run whose worker really dies: run 0 once (then it works), run 1 always; run 2 raises."""
    marker = Path(task.context) / f"died-{task.run_id}"
    if task.run_id == 1 or (task.run_id == 0 and not marker.exists()):
        marker.touch()
        os._exit(3)
    if task.run_id == 2:
        raise RuntimeError("this run always fails")
    return {"run_id": task.run_id, "run_hash": task.run_hash, "status": "ok", "error": "",
            "seed": task.seed, "value": task.seed * 10}


@pytest.mark.slow
def test_dead_workers_and_failures_are_retried_once_then_reported(tmp_path):
    """On a running scheduler (``--scheduler``): a real LocalCluster whose workers die."""
    tasks = [RunTask(run_id=i, run_hash=f"h{i}", seed=i, levels={}, context=str(tmp_path))
             for i in range(5)]
    with dask.config.set(LOCAL_CLUSTER_CONFIG), LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.ERROR) as cluster:
        out = run_tasks(tasks, tmp_path / TABLE, Executor("dask", address=cluster.scheduler_address),
                        fn=flaky_run)
    assert out.executor == f"Dask scheduler {cluster.scheduler_address}"
    table = pd.read_parquet(tmp_path / TABLE)
    assert list(table["run_id"]) == [0, 1, 2, 3, 4]
    assert list(table["status"]) == ["ok", "failed", "failed", "ok", "ok"]
    # runs 0-2 were tried twice; a run that was on a worker when it died may be too
    assert list(table["attempts"][:3]) == [2, 2, 2] and set(table["attempts"][3:]) <= {1, 2}
    assert "KilledWorker" in table.loc[1, "error"]
    assert "this run always fails" in table.loc[2, "error"]
    assert table.loc[4, "value"] == 40
    assert out.failed == 2 and out.retried >= 3
