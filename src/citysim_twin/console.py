"""Console helpers for the CLI: logging setup and progress bars (rich), all on stderr.

The library logs through :mod:`logging` and reports progress through :func:`progress`; both are
quiet unless the CLI (or the user) configured them, so library use stays silent.
"""

from __future__ import annotations

import logging
import sys
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from typing import TypeVar

from rich.console import Console
from rich.logging import RichHandler
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

T = TypeVar("T")
_state = {"progress": False}
stderr = Console(stderr=True)
if not stderr.is_terminal:  # logs and errors piped to a file/script: one line per message
    stderr = Console(stderr=True, width=400, soft_wrap=True)


def setup_logging(verbosity: int = 0, *, show_progress: bool | None = None) -> None:
    """Configure the ``citysim_twin`` logger: -1 quiet (warnings), 0 info, 1+ debug."""
    level = logging.WARNING if verbosity < 0 else logging.INFO if verbosity == 0 else logging.DEBUG
    logger = logging.getLogger("citysim_twin")
    logger.handlers.clear()
    if stderr.is_terminal:
        handler: logging.Handler = RichHandler(console=stderr, show_path=False, show_time=False,
                                               markup=False)
        handler.setFormatter(logging.Formatter("%(message)s"))
    else:  # piped to a file or a script: plain, unwrapped lines
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(levelname)s %(message)s"))
    logger.addHandler(handler)
    logger.setLevel(level)
    if show_progress is None:  # bars only where a person watches a terminal
        show_progress = verbosity >= 0 and stderr.is_terminal
    _state["progress"] = show_progress


@contextmanager
def progress_task(description: str, total: float | None) -> Iterator:
    """Context manager yielding ``advance(n=1)``; shows a bar when the CLI enabled progress."""
    if not _state["progress"]:
        yield lambda n=1: None
        return
    columns = [
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
    ]
    with Progress(*columns, console=stderr) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


def progress(iterable: Iterable[T], description: str, total: int | None = None) -> Iterator[T]:
    """Iterate with a progress bar (when enabled)."""
    if total is None and hasattr(iterable, "__len__"):
        total = len(iterable)  # type: ignore[arg-type]
    with progress_task(description, total) as advance:
        for item in iterable:
            yield item
            advance()


def echo(text: str = "") -> None:
    """Print a CLI result line on stdout (commands only; the library never prints)."""
    sys.stdout.write(text + "\n")
