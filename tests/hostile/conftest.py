"""The bad-input corpus's runner: the real CLI in a child process under a memory limit.

Every case of the corpus (tests/hostile/test_hostile_*.py) runs ``citysim-twin ARGS`` through
:func:`run_cli`, which starts a fresh Python, caps its data segment (``RLIMIT_DATA``: heap and
private anonymous mappings, what an absurd allocation grows) and reports the exit code, the
output and the child's peak resident memory. A case then checks the exit code, that the message
names the culprit, that no traceback was printed, that memory stayed bounded and that nothing was
left behind (:func:`leftovers`).

Faults a case may inject (all optional): ``file_size_limit`` (``RLIMIT_FSIZE`` with ``SIGXFSZ``
ignored, so a write past it fails with ``EFBIG`` as on a full disk), ``prelude`` (Python run in
the child before the CLI, e.g. to make one writer fail) and ``interrupt_when`` (a glob under the
working folder: SIGINT is sent to the child as soon as a path matches, as a user's Ctrl-C).
With ``CITYSIM_TWIN_TEST_RECORD=FILE`` every run appends one JSON line (test, args, exit code,
peak MB) to FILE: the table of cases of a closing note.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from citysim_twin.paths import scenarios_dir

MEMORY_LIMIT_BYTES = 2 * 1024**3
"""No input below 10 MB may make a command use more than this (issue: hostile inputs)."""

_WRAPPER = r"""
import atexit, json, os, resource, sys
limit = int(os.environ["CITYSIM_TWIN_TEST_MEM_LIMIT"])
resource.setrlimit(resource.RLIMIT_DATA, (limit, limit))
fsize = os.environ.get("CITYSIM_TWIN_TEST_FSIZE")
if fsize:
    import signal
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (int(fsize), int(fsize)))
prelude = os.environ.get("CITYSIM_TWIN_TEST_PRELUDE")
if prelude:
    exec(prelude)
report = os.environ["CITYSIM_TWIN_TEST_RUSAGE"]
def _peak():
    with open(report, "w") as fh:
        json.dump({"maxrss_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss}, fh)
atexit.register(_peak)
from citysim_twin.cli import main
code = main(sys.argv[1:])
sys.stdout.flush(); sys.stderr.flush()
_peak()
os._exit(code)
"""


@dataclass(frozen=True)
class CliRun:
    """One CLI run: exit code, captured output, peak RSS [MB] (None when the child died hard)."""

    code: int
    stdout: str
    stderr: str
    peak_mb: float | None

    @property
    def output(self) -> str:
        return self.stdout + self.stderr

    def assert_user_error(self, *needles: str) -> None:
        """Exit 2, one clear message containing every needle, no traceback."""
        assert self.code == 2, f"exit {self.code}, expected 2:\n{self.output[-3000:]}"
        assert "Traceback" not in self.output, self.output[-3000:]
        for needle in needles:
            assert needle in self.output, f"{needle!r} not in:\n{self.output[-3000:]}"


def run_cli(args: list[str], *, cwd: Path, timeout: float = 300.0,
            memory_limit: int = MEMORY_LIMIT_BYTES, env: dict[str, str] | None = None,
            file_size_limit: int | None = None, prelude: str | None = None,
            interrupt_when: str | None = None) -> CliRun:
    """``citysim-twin *args`` in a child process with its data segment capped at ``memory_limit``
    (and the faults of the module docstring injected)."""
    rusage = cwd / f".rusage-{os.getpid()}-{abs(hash(tuple(args)))}.json"
    child_env = {**os.environ, **(env or {}),
                 "CITYSIM_TWIN_TEST_MEM_LIMIT": str(int(memory_limit)),
                 "CITYSIM_TWIN_TEST_RUSAGE": str(rusage)}
    if file_size_limit is not None:
        child_env["CITYSIM_TWIN_TEST_FSIZE"] = str(int(file_size_limit))
    if prelude is not None:
        child_env["CITYSIM_TWIN_TEST_PRELUDE"] = prelude
    command = [sys.executable, "-c", _WRAPPER, *map(str, args)]
    if interrupt_when is None:
        proc = subprocess.run(command, cwd=cwd, env=child_env, capture_output=True, text=True,
                              timeout=timeout)
        code, out, err = proc.returncode, proc.stdout, proc.stderr
    else:
        code, out, err = _run_interrupted(command, cwd, child_env, interrupt_when, timeout)
    peak = None
    if rusage.exists():
        peak = json.loads(rusage.read_text())["maxrss_kib"] / 1024.0
        rusage.unlink()
    record = os.environ.get("CITYSIM_TWIN_TEST_RECORD")  # a table of cases: one JSON line each
    if record:
        with open(record, "a", encoding="utf-8") as fh:
            fh.write(json.dumps({"test": os.environ.get("PYTEST_CURRENT_TEST", ""),
                                 "args": list(map(str, args)), "code": code,
                                 "peak_mb": peak}) + "\n")
    return CliRun(code, out, err, peak)


def _run_interrupted(command: list[str], cwd: Path, env: dict[str, str], pattern: str,
                     timeout: float) -> tuple[int, str, str]:
    """Run ``command``; SIGINT it once a path matching ``pattern`` (under ``cwd``) appears."""
    with subprocess.Popen(command, cwd=cwd, env=env, stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True) as proc:
        deadline = time.monotonic() + timeout
        while proc.poll() is None and time.monotonic() < deadline:
            if any(cwd.glob(pattern)):
                proc.send_signal(signal.SIGINT)
                break
            time.sleep(0.002)
        out, err = proc.communicate(timeout=max(1.0, deadline - time.monotonic()))
        return proc.returncode, out, err


def leftovers(folder: Path) -> list[str]:
    """Files and folders under ``folder`` (relative, sorted): what a failed run left behind."""
    if not folder.exists():
        return []
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def cli(tmp_path, monkeypatch):
    """Runner bound to a private working folder and a private cache (``CITYSIM_TWIN_CACHE``)."""
    cache = tmp_path / "cache"

    def run(*args: str | Path, **kw) -> CliRun:
        env = {"CITYSIM_TWIN_CACHE": str(cache), **kw.pop("env", {})}
        return run_cli(list(map(str, args)), cwd=tmp_path, env=env, **kw)

    return run


@pytest.fixture(scope="session")
def bundled_sample() -> Path:
    """The bundled short synthetic recording of intersection_a (a minute of tracks)."""
    return scenarios_dir() / "samples" / "intersection_a"
