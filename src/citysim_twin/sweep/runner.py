"""Where and how a sweep's runs execute: Dask (a ``LocalCluster`` or a running scheduler) or in
this process, one task per run, each failure retried once, rows streamed to Parquet.

* **One task per run**, submitted at once; results are taken as they finish (any order).
* **Retry once**: a run that raises, or whose worker dies (Dask reports ``KilledWorker``; the
  local cluster is started with ``distributed.scheduler.allowed-failures = 0`` so the first death
  counts, and ``worker-saturation = 1`` keeps queued tasks off a worker that may die), is
  submitted once more; a second failure gives a row with ``status = "failed"`` and
  the error, and the sweep goes on.
* **Streaming**: after every finished run the table (:data:`TABLE`) is rewritten atomically
  (temporary file + rename) with every row so far, sorted by ``run_id``: an interrupted sweep
  keeps every finished row and never leaves a torn file.
* **Resume**: rows of the existing table whose ``run_hash`` is a run of this sweep and whose
  status is ``ok`` are kept and not run again; failed runs are run again.

A run's wall time, peak memory (:func:`peak_rss_mb` of its process) and worker go to the report, not
to the table, so the table is the same wherever the runs ran.
"""

from __future__ import annotations

import logging
import os
import queue
import resource
import socket
import time
import traceback
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from citysim_twin.errors import UserInputError
from citysim_twin.fileio import atomic_write_bytes
from citysim_twin.safety.analysis import events_parquet_bytes
from citysim_twin.sweep.run import RunTask, run_one
from citysim_twin.sweep.spec import FACTORS

log = logging.getLogger(__name__)

TABLE = "sweep_runs.parquet"
KEY_COLUMNS = ("run_id", "run_hash", "status", "error", "attempts", "seed", *FACTORS)
MAX_ATTEMPTS = 2
"""A run is tried at most this often (the first try and one retry)."""

LOCAL_CLUSTER_CONFIG = {"distributed.scheduler.allowed-failures": 0,
                        "distributed.scheduler.worker-saturation": 1.0,
                        "distributed.nanny.pre-spawn-environ": {"OMP_NUM_THREADS": 1,
                                                                "MKL_NUM_THREADS": 1,
                                                                "OPENBLAS_NUM_THREADS": 1}}
"""Dask settings of the local cluster: a task whose worker dies fails at once (the sweep retries
it once itself), a worker holds only the task it runs (a death hits no queued task), and the
workers get one BLAS/OpenMP thread but not Dask's default ``MALLOC_TRIM_THRESHOLD_=65536``: with
it a replay + conflict run took 1.5x as long (bench_sweep: 10.4 s against 6.7 s serially)."""

RunFn = Callable[[RunTask], dict]
OnProgress = Callable[[int, int, int], None]
"""``on_progress(done, failed, total)`` after every finished run (and once at the start)."""


@dataclass(frozen=True)
class Executor:
    """``kind`` ``dask`` (``address`` a scheduler, else a ``LocalCluster`` of ``workers``
    processes with one thread each) or ``serial`` (this process)."""

    kind: str = "dask"
    workers: int = 2
    address: str | None = None
    connect_timeout_s: float = 10.0

    def describe(self) -> str:
        if self.kind == "serial":
            return "this process (serial)"
        if self.address:
            return f"Dask scheduler {self.address}"
        return f"Dask LocalCluster ({self.workers} worker processes, 1 thread each)"


@dataclass
class SweepOutcome:
    table: pd.DataFrame
    ran: int
    resumed: int
    failed: int
    retried: int
    wall_s: float
    executor: str
    runs: list[dict] = field(default_factory=list)  # per run: wall_s, peak_rss_mb, worker


def peak_rss_mb() -> float:
    """Peak resident memory of this process [MiB]: ``VmHWM`` of ``/proc/self/status`` (its own
    address space; ``ru_maxrss`` would carry the parent's peak across fork + exec), else
    ``ru_maxrss``."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except (OSError, ValueError):
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def execute(fn: RunFn, task: RunTask) -> dict:
    """Run ``fn(task)`` and measure it (in the worker): {row, wall_s, peak_rss_mb, worker}."""
    t0 = time.perf_counter()
    row = fn(task)
    return {"row": row, "wall_s": time.perf_counter() - t0, "peak_rss_mb": peak_rss_mb(),
            "worker": f"{socket.gethostname()}:{os.getpid()}"}


def order_columns(df: pd.DataFrame, like: Iterable[str] = ()) -> pd.DataFrame:
    """Key columns first, then the columns of a run's row in their order, then the rest sorted."""
    first = [c for c in KEY_COLUMNS if c in df]
    seen = [c for c in like if c in df and c not in first]
    rest = sorted(c for c in df if c not in first and c not in seen)
    return df[first + seen + rest]


class TableWriter:
    """The streamed result table: every row so far, rewritten atomically after each run."""

    def __init__(self, path: Path, keep: pd.DataFrame | None = None):
        self.path = path
        self.rows: dict[int, dict] = {}
        self.order: list[str] = []
        if keep is not None:
            for rec in keep.to_dict("records"):
                self.rows[int(rec["run_id"])] = rec
            self.order = list(keep.columns)

    def add(self, row: dict) -> None:
        self.rows[int(row["run_id"])] = row
        if row.get("status") == "ok" and len(row) > len(self.order):
            self.order = list(row)
        self.write()

    def frame(self) -> pd.DataFrame:
        df = pd.DataFrame([self.rows[k] for k in sorted(self.rows)])
        return order_columns(df, self.order) if len(df) else df

    def write(self) -> None:
        atomic_write_bytes(self.path, events_parquet_bytes(self.frame()))


def finished_rows(path: Path, tasks: list[RunTask]) -> pd.DataFrame | None:
    """Rows of an earlier (interrupted) sweep's table to keep: ok runs of this design."""
    if not path.is_file():
        return None
    try:
        old = pd.read_parquet(path)
    except (OSError, ValueError) as exc:
        log.warning("%s: unreadable (%s); the sweep starts afresh", path, exc)
        return None
    by_hash = {t.run_hash: t.run_id for t in tasks}
    if not {"run_hash", "status", "run_id"} <= set(old.columns):
        return None
    keep = old[old["run_hash"].isin(list(by_hash)) & (old["status"] == "ok")].copy()
    keep["run_id"] = keep["run_hash"].map(by_hash).astype("int64")
    dropped = len(old) - len(keep)
    if dropped:
        log.info("%s: %d row(s) of other or failed runs are not kept", path, dropped)
    return keep.sort_values("run_id").reset_index(drop=True)


def failed_row(task: RunTask, error: str, attempts: int) -> dict:
    return {"run_id": task.run_id, "run_hash": task.run_hash, "status": "failed",
            "error": error[-2000:], "attempts": attempts, "seed": task.seed} | dict(task.levels)


def run_tasks(tasks: list[RunTask], table: Path, executor: Executor, *, fn: RunFn = run_one,
              on_progress: OnProgress | None = None) -> SweepOutcome:
    """Run every task not finished in ``table`` yet; stream rows into ``table``."""
    t0 = time.perf_counter()
    keep = finished_rows(table, tasks)
    writer = TableWriter(table, keep)
    done_hashes = set(keep["run_hash"]) if keep is not None else set()
    todo = [t for t in tasks if t.run_hash not in done_hashes]
    resumed = len(tasks) - len(todo)
    if resumed:
        log.info("resuming: %d of %d runs already finished in %s", resumed, len(tasks), table)
    state = {"done": resumed, "failed": 0, "retried": 0}
    meta: list[dict] = []
    total = len(tasks)
    if on_progress:
        on_progress(state["done"], 0, total)

    def finish(task: RunTask, result: dict | None, error: str | None, attempts: int) -> None:
        if result is not None:
            row = dict(result["row"]) | {"attempts": attempts}
            meta.append({k: v for k, v in result.items() if k != "row"} | {"run_id": task.run_id})
        else:
            row = failed_row(task, error or "unknown error", attempts)
            state["failed"] += 1
            log.warning("sweep run %d failed after %d attempts: %s", task.run_id, attempts,
                        (error or "").strip().splitlines()[-1:] or "")
        writer.add(row)
        state["done"] += 1
        if on_progress:
            on_progress(state["done"], state["failed"], total)

    if todo:
        if executor.kind == "serial":
            _serial(todo, fn, finish, state)
        elif executor.kind == "dask":
            _dask(todo, fn, finish, state, executor)
        else:
            raise UserInputError(f"unknown sweep executor {executor.kind!r}")
    if not writer.rows:
        writer.write()
    meta.sort(key=lambda m: m["run_id"])
    return SweepOutcome(writer.frame(), len(todo), resumed, state["failed"], state["retried"],
                        time.perf_counter() - t0, executor.describe(), meta)


def _serial(todo, fn, finish, state) -> None:
    for task in todo:
        for attempt in range(1, MAX_ATTEMPTS + 1):
            try:
                result = execute(fn, task)
            except Exception:  # noqa: BLE001 - any failure of a run is reported, not fatal
                if attempt < MAX_ATTEMPTS:
                    state["retried"] += 1
                    continue
                finish(task, None, traceback.format_exc(), attempt)
            else:
                finish(task, result, None, attempt)
            break


def _restore_environ(saved: dict[str, str]) -> None:
    """Undo what spawning Dask workers wrote into ``os.environ`` (later processes this one
    starts, e.g. a process pool, would inherit the workers' settings)."""
    for key in set(os.environ) - set(saved):
        del os.environ[key]
    for key, value in saved.items():
        if os.environ.get(key) != value:
            os.environ[key] = value


def _dask(todo, fn, finish, state, executor: Executor) -> None:
    import dask  # noqa: PLC0415 (dask/distributed: ~0.5 s import, sweeps only)
    from distributed import Client, LocalCluster  # noqa: PLC0415 (as above)

    cluster = None
    environ = dict(os.environ)  # the nanny writes its worker settings into this process's
    with dask.config.set(LOCAL_CLUSTER_CONFIG):
        if executor.address:
            try:
                client = Client(executor.address, timeout=f"{executor.connect_timeout_s:g}s")
            except (OSError, TimeoutError) as exc:
                raise UserInputError(f"cannot reach the Dask scheduler at {executor.address}: "
                                     f"{exc}") from None
            if not client.nthreads():
                client.close()
                raise UserInputError(f"the Dask scheduler at {executor.address} has no workers")
        else:
            cluster = LocalCluster(n_workers=executor.workers, threads_per_worker=1,
                                   processes=True, dashboard_address=":0",
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
    done: queue.Queue = queue.Queue()
    futures: dict[str, Any] = {}

    def submit(task: RunTask, attempt: int) -> None:
        fut = client.submit(execute, fn, task, key=f"sweep-{task.run_hash}-{attempt}",
                            pure=False)
        futures[str(fut.key)] = fut
        fut.add_done_callback(lambda f: done.put((task, attempt, f)))

    try:
        for task in todo:
            submit(task, 1)
        pending = len(todo)
        while pending:
            task, attempt, fut = done.get()
            futures.pop(str(fut.key), None)
            try:
                result = fut.result()
            except Exception as exc:  # noqa: BLE001 - a run's failure (or its worker's death)
                error = "".join(traceback.format_exception(exc))
                if attempt < MAX_ATTEMPTS:
                    state["retried"] += 1
                    log.info("sweep run %d failed (%s); retrying once", task.run_id,
                             type(exc).__name__)
                    submit(task, attempt + 1)
                    continue
                finish(task, None, error, attempt)
            else:
                finish(task, result, None, attempt)
            pending -= 1
    finally:
        for fut in list(futures.values()):
            fut.cancel()
        client.close()
        if cluster is not None:
            cluster.close()
        _restore_environ(environ)
