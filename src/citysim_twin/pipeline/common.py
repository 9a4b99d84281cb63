"""What every job shares: the result type and the progress callback.

A job's result carries ``report`` (the dict written as its JSON report) and ``outputs`` (file
name or role → path of what it wrote). Long jobs take ``progress``: a factory
``progress(description, total) → context manager yielding advance(n)`` (the CLI passes
:func:`citysim_twin.console.progress_task`); without one they only log.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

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
