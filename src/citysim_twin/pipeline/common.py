"""What every job shares: the result type and the progress callback.

A job's result carries ``report`` (the dict written as its JSON report) and ``outputs`` (file
name or role → path of what it wrote). Long jobs take ``progress``: a factory
``progress(description, total) → context manager yielding advance(n)`` (the CLI passes
:func:`citysim_twin.console.progress_task`); without one they only log. Where a job writes:
:func:`site_folder` (``<out>/<name>`` after checking the name is one safe path component and
``out`` a writable folder).
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

from citysim_twin.errors import UserInputError, display_path
from citysim_twin.scenario import Scenario, load_scenario

Advance = Callable[[int], None]
"""Called with the number of work units just finished."""
Progress = Callable[[str, "float | None"], AbstractContextManager[Advance]]
"""``progress(description, total)`` → context manager yielding an :data:`Advance`."""


@contextmanager
def no_progress(description: str, total: float | None) -> Iterator[Advance]:
    """The default :data:`Progress`: nothing shown."""
    del description, total

    def advance(n: int = 1) -> None:
        del n

    yield advance


@dataclass
class JobResult:
    """A finished job: its report (as written to its JSON file) and the files it wrote."""

    report: dict
    outputs: dict[str, Path] = field(default_factory=dict)


SAFE_NAME = re.compile(r"^[A-Za-z0-9_-][A-Za-z0-9._-]{0,63}$")
"""A name that becomes one path component: safe characters, no leading dot, at most 64."""


def check_name(name: str | None, what: str) -> str:
    """``name`` when it is one safe path component (:data:`SAFE_NAME`), else ``UserInputError``.

    Every option or scenario value that becomes a folder or file name goes through here, so that
    nothing is ever written outside ``<out>`` (``..``, ``a/b``, an absolute path, ``.``).
    """
    if name is None or not SAFE_NAME.match(name):
        raise UserInputError(
            f"{what} {name!r}: a name must be one path component of letters, digits, '.', '_' "
            "and '-', not starting with '.', at most 64 characters"
        )
    return name


def check_out_root(out: str | Path, option: str = "--out") -> Path:
    """``out`` when it is (or can be created as) a writable folder, else ``UserInputError``."""
    out = Path(out)
    existing = out
    while not existing.exists() and existing != existing.parent:
        existing = existing.parent
    if not existing.is_dir():
        culprit = "is a file, not a folder" if existing == out else f"{existing} is not a folder"
        raise UserInputError(f"{option} {display_path(out)}: {culprit}")
    if not os.access(existing, os.W_OK | os.X_OK):
        culprit = "the folder is read-only" if existing == out else f"{existing} is read-only"
        raise UserInputError(f"{option} {display_path(out)}: {culprit} (no permission to write)")
    return out


def site_folder(out: str | Path, name: str, what: str = "site name") -> Path:
    """``<out>/<name>``: the output folder of a job, after checking ``out`` and ``name``."""
    return check_out_root(out) / check_name(name, what)


def load_site(site: str | Path) -> Scenario:
    """The scenario of a site name or ``.toml``, its name checked as a path component (it names
    ``<out>/<site>/`` and the cache's ``samples/<site>/``, ``networks/<site>/``)."""
    scenario = load_scenario(site)
    check_name(scenario.name, f"site name (of {site})")
    return scenario
