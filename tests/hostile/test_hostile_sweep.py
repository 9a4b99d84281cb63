"""Hostile sweep specs through ``citysim-twin sweep --spec``: refused before any run (exit 2,
the spec file and the TOML key named, bounded memory, no traceback, nothing written).

The defects these cases found: a 34 KB spec of 150 levels per factor built the full factorial
product (5·10⁸ runs) before the run-count check and died of MemoryError; a seed beyond SUMO's
C int was accepted (every run would fail in SUMO); a 5 MB level name ran and landed in every
report row (and any value was echoed whole into the message).
"""

from __future__ import annotations

import time

import pytest
from conftest import MEMORY_LIMIT_BYTES, leftovers

SITE = "intersection_a"
PEAK_MB = MEMORY_LIMIT_BYTES / 2**20


def many_levels(n: int) -> str:
    body = ["[sweep]", "seeds = [1, 2]"]
    for factor, setting in (("signal", 'program = "recorded"'), ("demand", "scale = 1.0"),
                            ("vtypes", 'source = "defaults"'), ("av_share", "share = 0.1")):
        for i in range(n):
            body += [f"[[factors.{factor}.levels]]", f'name = "l{i}"', setting]
    return "\n".join(body) + "\n"


LONG = "x" * 5_000_000
CASES = {
    "product": (many_levels(150), ["key 'factors'", "1012500000 runs", "100000"]),
    "seed": ("[sweep]\nseeds = [1099511627776]\n", ["key 'sweep.seeds'", "2147483647"]),
    "long name": (f'[[factors.demand.levels]]\nname = "{LONG}"\n',
                  ["factors.demand.levels[0].name", "5000002 characters"]),
    "long value": (f'[[factors.signal.levels]]\nname = "a"\nprogram = "{LONG}"\n',
                   ["factors.signal.levels[0].program", "characters)"]),
    "empty factor": ("[factors.demand]\nlevels = []\n", ["factors.demand.levels", "non-empty"]),
    "duplicate level": ('[[factors.demand.levels]]\nname = "a"\n[[factors.demand.levels]]\n'
                        'name = "a"\nscale = 2.0\n', ["'a' is used twice"]),
    "unknown key": ("[sweep]\nseed = 3\n", ["key 'sweep.seed'", "unknown key"]),
    "wrong type": ('[[factors.demand.levels]]\nname = "a"\nscale = "lots"\n',
                   ["factors.demand.levels[0].scale"]),
    "not toml": ("[sweep\nseeds = \n", ["not a readable TOML file"]),
    "latin-1": (None, ["not a readable TOML file"]),
}


@pytest.mark.parametrize("case", list(CASES))
def test_hostile_sweep_spec_is_refused_before_any_run(cli, tmp_path, case):
    text, needles = CASES[case]
    spec = tmp_path / "spec.toml"
    if text is None:
        spec.write_bytes(b'[sweep]\nname = "Stra\xdfe"\n')
    else:
        spec.write_text(text, encoding="utf-8")
    t0 = time.monotonic()
    run = cli("sweep", SITE, "--spec", spec, "--out", "out")
    run.assert_user_error("spec.toml", *needles)
    assert time.monotonic() - t0 < 30  # before the recording is read or a network built
    assert len(run.output) < 20_000  # the message does not echo a 5 MB value
    assert run.peak_mb is not None and run.peak_mb < PEAK_MB, run.peak_mb
    assert leftovers(tmp_path / "out") == []


SPEC = ("[sweep]\nduration_s = 8\nseeds = [{seed}]\n[[factors.demand.levels]]\n"
        "name = 'observed'\n[[factors.demand.levels]]\nname = 'less'\nscale = 0.5\n")
REPORT_SET = ("sweep_report.json", "sweep_report.html", "sweep_plots")
FAIL_HTML = ("import citysim_twin.sweep.report as r, errno\n"
             "def full(*a, **k):\n"
             "    raise OSError(errno.ENOSPC, 'No space left on device')\n"
             "r.atomic_write_text = full\n")  # the html, after the plots were written


def test_sweep_report_set_survives_a_full_disk_while_it_is_written(cli, tmp_path,
                                                                   bundled_sample):
    """The second sweep's report fails half-way (plots written, html not): the first sweep's
    report, html and plots stay as they were, with no staging folder left; exit 2."""
    spec = tmp_path / "spec.toml"
    args = ["sweep", SITE, "--spec", spec, "--data", bundled_sample, "--out", "out",
            "--workers", "1"]
    spec.write_text(SPEC.format(seed=1))
    first = cli(*args)
    assert first.code == 0, first.output[-3000:]
    site = tmp_path / "out" / SITE
    def report_set() -> dict[str, bytes]:  # the table is streamed apart (resumable)
        return {str(p.relative_to(site)): p.read_bytes() for p in sorted(site.rglob("*"))
                if p.is_file() and p.parts[len(site.parts)] in REPORT_SET}

    before = report_set()
    assert "sweep_report.json" in before and any(k.startswith("sweep_plots/") for k in before)
    spec.write_text(SPEC.format(seed=2))
    run = cli(*args, prelude=FAIL_HTML)
    run.assert_user_error(f"out/{SITE}", "No space left", "unchanged")
    assert report_set() == before
    assert not [p for p in site.iterdir() if p.name.startswith(".staging-")]
