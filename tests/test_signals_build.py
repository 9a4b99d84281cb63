"""End to end: ``citysim-twin build intersection_a --signal-log FILE`` for a CitySim CSV, an
ATSPM log (NEMA mapping in the scenario), a SinD state-change log (light mapping in the
scenario), a UTDF plan and a SUMO tlLogic, each on a real netconvert build; the replay program
shows 0 mismatched steps, and the actuated program runs in SUMO."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest

from citysim_twin.cli import main
from citysim_twin.paths import scenarios_dir

DATA = Path(__file__).parent / "data" / "signals"
TRUTH = json.loads((DATA / "actuated_truth.json").read_text())

pytestmark = pytest.mark.slow


def _toml_table(name: str, table: dict[str, str]) -> str:
    return f"\n[{name}]\n" + "".join(f'"{k}" = "{v}"\n' for k, v in table.items())


def scenario_with(tmp_path: Path, extra: str) -> Path:
    """intersection_a's scenario with absolute paths, plus ``extra`` TOML tables."""
    source = scenarios_dir() / "intersection_a.toml"
    text = source.read_text().replace('"../networks/', f'"{source.parent.parent}/networks/')
    text = text.replace('sample = "samples/', f'sample = "{source.parent}/samples/')
    path = tmp_path / "intersection_a.toml"
    path.write_text(text + extra)
    return path


def build(tmp_path: Path, site: str | Path, signal_log: Path, *extra: str) -> dict:
    out = tmp_path / "out"
    assert main(["build", str(site), "--signal-log", str(signal_log), "--out", str(out),
                 *extra]) == 0
    folder = out / "intersection_a"
    report = json.loads((folder / "build_report.json").read_text())
    assert report["signal_mismatch_steps"] == 0
    assert report["signal_check_model_step"]["mismatch_steps"] == 0
    programs = report["signal_programs"]
    assert set(programs) == {"replay", "fixed_time", "actuated"}
    for program in programs.values():
        assert (folder / program["file"]).is_file()
    quality = report["signal_quality"]
    assert set(quality) == {"log", "fixed_time", "actuated"}
    report["folder"] = str(folder)
    return report


def _actuated_runs(folder: Path) -> None:
    """The actuated program loads and runs 5 minutes in SUMO."""
    net = next(folder.glob("*.net.xml"))
    actuated = next(folder.glob("*.actuated.add.xml"))
    proc = subprocess.run(["sumo", "-n", str(net), "-a", str(actuated), "--end", "300",
                           "--no-step-log", "true"], capture_output=True, text=True, timeout=120,
                          check=False)
    assert proc.returncode == 0, proc.stderr[-2000:]


def _check_actuated_log_figures(report: dict) -> None:
    log = report["signal_quality"]["log"]
    assert log["cycle_detection"]["method"] == "barrier"
    assert log["cycle_s"]["n"] == len(TRUTH["cycle_lengths_s"])
    assert log["cycle_s"]["median"] == pytest.approx(TRUTH["median_cycle_s"])
    assert report["fixed_time_plan"]["cycle_s"] == pytest.approx(TRUTH["median_cycle_s"], abs=1)


def test_build_with_citysim_csv(tmp_path):
    report = build(tmp_path, "intersection_a", DATA / "actuated-citysim-signal.csv")
    assert report["signal_source"] == "citysim"
    _check_actuated_log_figures(report)
    _actuated_runs(Path(report["folder"]))


def test_build_with_atspm_log_and_nema_mapping(tmp_path):
    nema = _toml_table("signals.nema.phases", TRUTH["nema_phases"]) + \
        _toml_table("signals.nema.overlaps", TRUTH["nema_overlaps"]) + \
        '\n[signals.nema]\ndevice = "1042"\n'
    site = scenario_with(tmp_path, nema)
    report = build(tmp_path, site, DATA / "atspm_actuated.csv")
    assert report["signal_source"] == "atspm"
    assert report["signal_input"]["notes"]["device"] == "1042"
    _check_actuated_log_figures(report)


def test_build_with_sind_state_changes(tmp_path):
    site = scenario_with(tmp_path, _toml_table("signals.lights", TRUTH["sind_lights"]))
    report = build(tmp_path, site, DATA / "sind_traffic_lights.csv", "--signal-format", "sind")
    assert report["signal_source"] == "state_changes"
    assert report["signal_input"]["notes"]["layout"] == "sind"
    _check_actuated_log_figures(report)


def test_build_with_utdf_plan_then_its_sumo_program(tmp_path):
    report = build(tmp_path, "intersection_a", DATA / "utdf_intersection_a.csv")
    assert report["signal_source"] == "utdf"
    assert report["signal_input"]["kind"] == "plan"
    assert report["fixed_time_plan"]["cycle_s"] == pytest.approx(160.0)
    assert report["signal_quality"]["log"]["cycle_s"]["std"] == pytest.approx(0.0)
    # the fixed-time program written by that build, read back as a SUMO tlLogic
    fixed = next(Path(report["folder"]).glob("*.fixed_time.add.xml"))
    again = tmp_path / "again"
    again.mkdir()
    copy = again / "plan.add.xml"
    copy.write_bytes(fixed.read_bytes())
    report2 = build(again, "intersection_a", copy)
    assert report2["signal_source"] == "sumo"
    assert report2["fixed_time_plan"]["splits_s"] == pytest.approx(
        report["fixed_time_plan"]["splits_s"])
