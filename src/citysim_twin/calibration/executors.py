"""Where the per-pair fits run: a local process pool (spawn) or a Dask distributed cluster.

Both are ``concurrent.futures`` executors: :func:`open_executor` yields one. The local pool uses
the ``spawn`` start method (never fork a process that may hold libsumo). ``--scheduler
tcp://HOST:PORT`` connects to a running Dask scheduler (address checked first, connect timeout
:data:`CONNECT_TIMEOUT_S`) and uses ``Client.get_executor()``; its
workers must run one thread each (``dask worker --nthreads 1``) whenever SUMO-in-the-loop
backends are used, because libsumo holds one simulation per process and is not thread-safe.

The work unit is :class:`ChunkTask` (a fixed, worker-count-independent chunk of pairs), executed
by :func:`run_chunk` in the worker; results are plain JSON-friendly dicts.
"""

from __future__ import annotations

import logging
import multiprocessing
from collections.abc import Iterator
from concurrent.futures import Executor, ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from urllib.parse import urlsplit

from citysim_twin.calibration.fit import DESettings, fit_pairs
from citysim_twin.calibration.models import get_model
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.pairs import Pair
from citysim_twin.errors import UserInputError

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ChunkTask:
    """One chunk of pairs to fit with one configuration (picklable)."""

    pairs: tuple[Pair, ...]
    model: str
    objective: Objective
    settings: DESettings
    seed: int
    backend: str


def run_chunk(task: ChunkTask) -> list[dict]:
    """Fit every pair of the chunk (in the worker process); JSON-friendly results."""
    fits = fit_pairs(list(task.pairs), get_model(task.model), task.objective, seed=task.seed,
                     settings=task.settings, backend=task.backend)
    return [f.to_json() for f in fits]


SCHEDULER_SCHEMES = ("tcp", "tls", "ws", "wss")
"""Dask transport schemes of ``--scheduler SCHEME://HOST:PORT`` (plus ``inproc://``)."""
CONNECT_TIMEOUT_S = 10.0
"""How long connecting to a ``--scheduler`` may take before calibrate gives up [s]."""


def check_scheduler_address(address: str) -> str:
    """``address`` when it is ``SCHEME://HOST:PORT`` (port 1–65535) or ``inproc://…``.

    Checked without any network traffic, so a typo fails at once instead of after a connect
    timeout (``UserInputError`` naming ``--scheduler``).
    """
    usage = f"--scheduler must look like tcp://HOST:PORT, got {address!r}"
    scheme, sep, rest = address.partition("://")
    if scheme == "inproc" and sep and rest:
        return address
    if scheme not in SCHEDULER_SCHEMES or not sep:
        raise UserInputError(usage)
    try:
        parts = urlsplit(address)
        port = parts.port
    except ValueError:
        raise UserInputError(f"{usage} (the port must be a number 1-65535)") from None
    if not parts.hostname:
        raise UserInputError(f"{usage} (no host)")
    if port is None or not 1 <= port <= 65535:
        raise UserInputError(f"{usage} (the port must be a number 1-65535)")
    if parts.path not in ("", "/") or parts.query or parts.fragment or parts.username:
        raise UserInputError(f"{usage} (nothing may follow the port)")
    return address


def check_executor_options(scheduler: str | None, workers: int) -> None:
    """Validate ``--scheduler`` / ``--workers`` before any work starts (``UserInputError``)."""
    if scheduler is not None:
        check_scheduler_address(scheduler)
    if not scheduler and workers < 1:
        raise UserInputError(f"--workers must be >= 1, got {workers}")


@contextmanager
def open_executor(
    scheduler: str | None = None, workers: int = 2, *, needs_sumo: bool = False
) -> Iterator[tuple[Executor, str]]:
    """Yield ``(executor, description)``: local spawn pool, or Dask when ``scheduler`` is set."""
    check_executor_options(scheduler, workers)
    if scheduler:
        yield from _dask(scheduler, needs_sumo)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        yield pool, f"local process pool (spawn, {workers} workers)"


def _dask(address: str, needs_sumo: bool):
    try:
        from distributed import Client  # noqa: PLC0415 (distributed: ~0.3 s, Dask runs only: CLI start-up)
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise UserInputError(f"--scheduler needs dask[distributed]: {exc}") from None
    try:
        client = Client(address, timeout=f"{CONNECT_TIMEOUT_S:g}s")
    except (OSError, TimeoutError) as exc:
        raise UserInputError(f"cannot reach the Dask scheduler at {address}: {exc}") from None
    try:
        threads = client.nthreads()
        if not threads:
            raise UserInputError(f"the Dask scheduler at {address} has no workers")
        many = {w: n for w, n in threads.items() if n != 1}
        if many and needs_sumo:
            raise UserInputError(
                f"Dask workers {sorted(many)} run more than one thread; SUMO-in-the-loop "
                "calibration needs one thread per worker (dask worker --nthreads 1)"
            )
        yield client.get_executor(), f"Dask {address} ({len(threads)} workers)"
    finally:
        client.close()
