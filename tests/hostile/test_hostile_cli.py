"""Hostile and unlucky use of the command line itself (issue 14, items 3, 4, 6 and 7).

Each case runs the real CLI in a child process (:func:`conftest.run_cli`) and checks the exit
code, the message, the peak memory and what was left behind:

* the last line of defence: an unexpected exception is one line (exit 1, ``-v`` for the
  traceback), an ``OSError`` of the user's files is exit 2 naming the path and the reason;
* names that become path components (``build --name``, a scenario's site name, ``export SITE``
  with ``--network``) are one safe component, else exit 2 and nothing is written outside ``<out>``;
* output sets are all-or-nothing: Ctrl-C or a full disk while a command writes leaves the
  previous set intact and no new file beside it; killed runs' staging folders are cleaned up;
* option values are checked before any work (``--out`` a file, ``--scheduler``, ``--duration``,
  ``--minutes``, ``--tile-size``, ``--tile-threshold``).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import pytest
from conftest import MEMORY_LIMIT_BYTES, CliRun, leftovers

from citysim_twin.paths import networks_dir, scenarios_dir

SITE = "intersection_a"
OSM = networks_dir() / SITE / f"{SITE}.reconstruction.osm"
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20
DISK_FULL_BYTES = 20_000
"""RLIMIT_FSIZE of the disk-full cases: below every command's largest output."""


def snapshot(folder: Path) -> dict[str, str]:
    """Relative path → SHA-256 of every file under ``folder`` (hidden ones included; a folder
    maps to ``<dir>``, so an empty staging folder left behind shows too)."""
    return {str(p.relative_to(folder)):
            hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "<dir>"
            for p in sorted(folder.rglob("*"))}


def assert_one_line_error(run: CliRun) -> str:
    """The ``error:`` line of stderr (exactly one) and no traceback."""
    assert "Traceback" not in run.output, run.output[-3000:]
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("error:")]
    assert len(lines) == 1, run.stderr[-3000:]
    return lines[0]


def assert_bounded(run: CliRun) -> None:
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb


# --- item 7: the CLI's last line of defence -------------------------------------------------
BOOM = ("import citysim_twin.pipeline as p\n"
        "def boom(*a, **k):\n    raise RuntimeError('the pipeline\\nbroke')\n"
        "p.info = boom\n")


def test_unexpected_exception_is_one_line_naming_the_command(cli):
    run = cli("info", SITE, prelude=BOOM)
    assert run.code == 1, run.output
    line = assert_one_line_error(run)
    for needle in ("citysim-twin info", "RuntimeError", "the pipeline broke", "-v"):
        assert needle in line, line
    assert_bounded(run)


def test_unexpected_exception_with_v_shows_the_traceback(cli):
    run = cli("-v", "info", SITE, prelude=BOOM)
    assert run.code == 1, run.output
    assert "Traceback" in run.stderr and "RuntimeError" in run.stderr


@pytest.mark.parametrize("exc, reason", [
    ("FileNotFoundError(2, 'No such file or directory', '/data/x.csv')", "No such file"),
    ("PermissionError(13, 'Permission denied', '/data/x.csv')", "Permission denied"),
    ("IsADirectoryError(21, 'Is a directory', '/data/x.csv')", "Is a directory"),
    ("OSError(30, 'Read-only file system', '/data/x.csv')", "Read-only"),
    ("OSError(28, 'No space left on device', '/data/x.csv')", "No space left"),
    ("OSError(27, 'File too large', '/data/x.csv')", "File too large"),
])
def test_os_error_of_user_files_exits_2_naming_path_and_reason(cli, exc, reason):
    prelude = ("import citysim_twin.pipeline as p\n"
               f"def boom(*a, **k):\n    raise {exc}\n"
               "p.info = boom\n")
    run = cli("info", SITE, prelude=prelude)
    run.assert_user_error("/data/x.csv", reason)
    assert_one_line_error(run)


def test_ctrl_c_still_exits_130(cli):
    prelude = ("import citysim_twin.pipeline as p\n"
               "def stop(*a, **k):\n    raise KeyboardInterrupt\n"
               "p.info = stop\n")
    run = cli("info", SITE, prelude=prelude)
    assert run.code == 130 and "Traceback" not in run.output, run.output


# --- item 3: names are one safe path component ----------------------------------------------
@pytest.mark.parametrize("name", ["..", ".", "a/b", "../../x", "/tmp/citysim-abs", ".hidden",
                                  "a b", "x" * 65, "a\\b"])
def test_build_name_is_one_safe_path_component(cli, tmp_path, name):
    (tmp_path / "provenance.json").write_text('{"mine": 1}\n')
    before = snapshot(tmp_path)
    run = cli("build", "--osm", OSM, "--name", name, "--out", "out")
    run.assert_user_error("--name", repr(name))
    assert snapshot(tmp_path) == before  # nothing written, the user's provenance.json intact
    assert leftovers(tmp_path / "out") == []
    assert not Path("/tmp/citysim-abs").exists()


@pytest.mark.parametrize("command", [
    ["conflicts", "evil.toml", "--data", "SAMPLE", "--out", "out"],
    ["info", "evil.toml"],  # its default recording would be synthesised into the cache
    ["synthesize", "evil.toml", "--minutes", "0.2"],  # default output: the cache
    ["export", "evil.toml", "--out", "out"],
])
def test_site_name_from_a_scenario_file_is_checked(cli, tmp_path, bundled_sample, command):
    text = (scenarios_dir() / f"{SITE}.toml").read_text()
    text = text.replace(f'name = "{SITE}"', 'name = "../evil"', 1)
    networks = (scenarios_dir() / "../networks").resolve()  # the copy's paths stay valid
    text = text.replace('"../networks/', f'"{networks}/')
    text = text.replace('sample = "samples/', f'sample = "{scenarios_dir()}/samples/')
    (tmp_path / "evil.toml").write_text(text)
    before = snapshot(tmp_path)
    run = cli(*[bundled_sample if a == "SAMPLE" else a for a in command])
    run.assert_user_error("site name", "../evil")
    assert snapshot(tmp_path) == before


def test_export_name_of_a_plain_network_is_checked(cli, tmp_path):
    built = cli("build", "--osm", OSM, "--name", "plain", "--out", "nets")
    assert built.code == 0, built.output
    run = cli("export", "../../x", "--network", "nets/plain/plain.net.xml", "--out", "out")
    run.assert_user_error("../../x")
    assert leftovers(tmp_path / "out") == []


# --- item 4: all-or-nothing output sets -----------------------------------------------------
def conflicts_args(sample: Path) -> list:
    return ["conflicts", SITE, "--data", sample, "--out", "out"]


@pytest.fixture
def old_conflicts(cli, tmp_path, bundled_sample) -> dict[str, str]:
    """A complete earlier conflicts output set (and a warm track cache)."""
    run = cli(*conflicts_args(bundled_sample))
    assert run.code == 0, run.output
    return snapshot(tmp_path / "out")


def test_conflicts_interrupted_while_writing_keeps_the_previous_set(cli, tmp_path,
                                                                    bundled_sample, old_conflicts):
    prelude = ("import citysim_twin.safety.analysis as a\n"
               "def stop(*args, **kw):\n    raise KeyboardInterrupt\n"
               "a.write_plots = stop\n")  # after the events files, before the plots and report
    run = cli(*conflicts_args(bundled_sample), "--ttc", "2", "4", prelude=prelude)
    assert run.code == 130, run.output
    assert snapshot(tmp_path / "out") == old_conflicts


def test_conflicts_ctrl_c_after_the_first_new_file_keeps_the_previous_set(
        cli, tmp_path, bundled_sample, old_conflicts):
    run = cli(*conflicts_args(bundled_sample), "--ttc", "2", "4",
              interrupt_when=f"out/{SITE}/.staging-*/new/*")
    assert run.code == 130, run.output
    assert "Traceback" not in run.output
    assert snapshot(tmp_path / "out") == old_conflicts


def test_conflicts_disk_full_keeps_the_previous_set(cli, tmp_path, bundled_sample,
                                                    old_conflicts):
    run = cli(*conflicts_args(bundled_sample), "--ttc", "2", "4",
              file_size_limit=DISK_FULL_BYTES)
    run.assert_user_error(f"out/{SITE}", "File too large", "unchanged")
    assert_one_line_error(run)
    assert_bounded(run)
    assert snapshot(tmp_path / "out") == old_conflicts


def test_staging_folders_of_killed_runs_are_cleaned_up(cli, tmp_path, bundled_sample,
                                                       old_conflicts):
    site = tmp_path / "out" / SITE
    dead = site / ".staging-conflicts-999999999-abc123"  # no such pid
    (dead / "new").mkdir(parents=True)
    (dead / "new" / "conflict_events.csv").write_text("partial")
    old = site / f".staging-conflicts-{os.getpid()}-old"  # a live pid, but two days old
    old.mkdir()
    two_days_ago = time.time() - 2 * 86400
    os.utime(old, (two_days_ago, two_days_ago))
    live = site / f".staging-conflicts-{os.getpid()}-live"  # a live run: kept
    live.mkdir()
    run = cli(*conflicts_args(bundled_sample))
    assert run.code == 0, run.output
    assert not dead.exists() and not old.exists() and live.exists()
    assert [p.name for p in site.iterdir() if p.name.startswith(".")] == [live.name]


def test_calibrate_killed_mid_write_keeps_the_previous_set_and_the_checkpoint(
        cli, tmp_path, bundled_sample):
    args = ["calibrate", SITE, "--data", bundled_sample, "--out", "out", "--min-duration", "10",
            "--max-pairs", "3", "--workers", "1"]
    first = cli(*args)
    assert first.code == 0, first.output
    site = tmp_path / "out" / SITE
    old = {k: v for k, v in snapshot(site).items() if not k.startswith(".checkpoint")}
    prelude = ("import citysim_twin.calibration.run as r\n"
               "real, calls = r.write_text, []\n"
               "def write_text(path, text):\n"
               "    calls.append(path)\n"
               "    if len(calls) == 2:\n"
               "        raise KeyboardInterrupt\n"
               "    return real(path, text)\n"
               "r.write_text = write_text\n")  # after the vTypes, before the pairs table
    run = cli(*args, "--seed", "1", prelude=prelude)
    assert run.code == 130, run.output
    now = snapshot(site)
    assert {k: v for k, v in now.items() if not k.startswith(".checkpoint")} == old
    assert [k for k in now if k.startswith(".checkpoint/")], "the fitted pairs were lost"
    resumed = cli(*args, "--seed", "1")
    assert resumed.code == 0 and "taken from the checkpoint" in resumed.stdout, resumed.output


# --- item 6: options checked before any work; disk full in the other writers --------------
@pytest.mark.parametrize("command", [
    ["conflicts", SITE],
    ["calibrate", SITE],
    ["replay", SITE],
    ["export", SITE],
    ["synthesize", SITE],
    ["build", "--osm", OSM, "--name", "plain"],
])
def test_out_that_is_a_file_exits_2_naming_it(cli, tmp_path, command):
    (tmp_path / "taken").write_text("a file\n")
    t0 = time.monotonic()
    run = cli(*command, "--out", "taken")
    run.assert_user_error("--out", "taken", "not a folder")
    assert time.monotonic() - t0 < 60  # refused before any work (no sample is synthesised)
    assert (tmp_path / "taken").read_text() == "a file\n"


@pytest.fixture
def read_only_folder(tmp_path):
    """A folder this process may not write into: a mode 0555 folder, or (root writes into
    those) the kernel's read-only /proc/sys."""
    if os.geteuid() != 0:
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(0o555)
        yield ro
        ro.chmod(0o755)
        return
    if os.access("/proc/sys", os.W_OK) or not os.path.isdir("/proc/sys"):
        pytest.skip("root, and no read-only folder to try")
    yield Path("/proc/sys")


def test_out_in_a_read_only_folder_exits_2_naming_it(cli, read_only_folder, bundled_sample):
    before = sorted(p.name for p in read_only_folder.iterdir())
    out = read_only_folder / "citysim-out"
    run = cli("conflicts", SITE, "--data", bundled_sample, "--out", out)
    run.assert_user_error("--out", str(read_only_folder), "read-only")
    assert sorted(p.name for p in read_only_folder.iterdir()) == before


@pytest.mark.parametrize("address", ["tcp://", "tcp://:8786", "tcp://host:port",
                                     "tcp://host:99999", "tcp://host", "localhost:8786"])
def test_bad_scheduler_address_exits_2_at_once(cli, address):
    t0 = time.monotonic()
    run = cli("calibrate", SITE, "--scheduler", address, "--out", "out")
    run.assert_user_error("--scheduler", address)
    assert time.monotonic() - t0 < 60  # before the recording is read (or synthesised)


def test_replay_negative_duration_exits_2(cli):
    run = cli("replay", SITE, "--duration", "-5", "--out", "out")
    run.assert_user_error("--duration", "> 0")


@pytest.mark.parametrize("minutes", ["-5", "0", "nan"])
def test_synthesize_non_positive_minutes_exits_2(cli, minutes):
    run = cli("synthesize", SITE, "--minutes", minutes, "--out", "out")
    run.assert_user_error("--minutes", "> 0 minutes")


@pytest.mark.parametrize("option, value", [
    ("--tile-size", "0"), ("--tile-size", "nan"), ("--tile-size", "-10"), ("--tile-size", "inf"),
    ("--tile-threshold", "0"), ("--tile-threshold", "-3"),
])
def test_export_bad_tiling_exits_2(cli, tmp_path, option, value):
    run = cli("export", SITE, option, value, "--out", "out")
    run.assert_user_error(option, value)
    assert leftovers(tmp_path / "out") == []


def _assert_disk_full(run: CliRun, folder: Path, before: dict[str, str]) -> None:
    run.assert_user_error("File too large")
    assert_one_line_error(run)
    assert_bounded(run)
    assert snapshot(folder) == before


def test_build_disk_full_keeps_the_previous_build(cli, tmp_path):
    assert cli("build", "--osm", OSM, "--name", "plain", "--out", "out").code == 0
    before = snapshot(tmp_path / "out")
    run = cli("build", "--osm", OSM, "--name", "plain", "--out", "out",
              file_size_limit=DISK_FULL_BYTES)
    _assert_disk_full(run, tmp_path / "out", before)


def test_replay_disk_full_keeps_the_previous_replay(cli, tmp_path, bundled_sample):
    args = ["replay", SITE, "--data", bundled_sample, "--out", "out", "--duration", "20"]
    assert cli(*args).code == 0
    before = snapshot(tmp_path / "out")
    _assert_disk_full(cli(*args, file_size_limit=DISK_FULL_BYTES), tmp_path / "out", before)


def test_export_disk_full_keeps_the_previous_export(cli, tmp_path):
    args = ["export", SITE, "--out", "out", "--no-validate"]
    assert cli(*args).code == 0
    before = snapshot(tmp_path / "out")
    _assert_disk_full(cli(*args, file_size_limit=DISK_FULL_BYTES), tmp_path / "out", before)


def test_synthesize_disk_full_keeps_the_previous_recording(cli, tmp_path):
    args = ["synthesize", SITE, "--minutes", "0.2", "--out", "out"]
    assert cli(*args).code == 0
    before = snapshot(tmp_path / "out")
    run = cli(*args, "--seed", "3", file_size_limit=DISK_FULL_BYTES)
    _assert_disk_full(run, tmp_path / "out", before)
    assert not [p for p in (tmp_path / "out").iterdir() if p.name.startswith(".staging-")]

