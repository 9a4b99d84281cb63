"""Atomic, deterministic file output and content hashing.

Every output of the package goes through here so that an interrupted run never leaves a
half-written file: data is written to a temporary sibling and renamed into place; a command's
whole output set is staged and swapped in at once, its report last (:class:`OutputSet`).
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import re
import resource
import shutil
import signal
import tempfile
import threading
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from citysim_twin.errors import UserInputError, display_path


def atomic_write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.chmod(tmp, _default_file_mode())  # mkstemp creates 0600; outputs are ordinary files
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        if exc.filename is None:  # a failed write() names no file: name the output
            raise OSError(exc.errno, exc.strerror or str(exc), str(path)) from exc
        raise
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _default_file_mode() -> int:
    """0666 minus the process umask (what ``open(path, "w")`` would give)."""
    return 0o666 & ~_umask()


def atomic_write_text(path: str | Path, text: str) -> Path:
    """Write UTF-8 text atomically."""
    return atomic_write_bytes(path, text.encode("utf-8"))


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars/arrays, Paths and tuples into plain JSON types."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, float) and obj != obj:  # NaN is not JSON
        return None
    return obj


def write_json(path: str | Path, data: Any) -> Path:
    """Write a JSON report atomically: sorted keys, indent 2, trailing newline."""
    text = json.dumps(to_jsonable(data), indent=2, sort_keys=True, allow_nan=False) + "\n"
    return atomic_write_text(path, text)


@contextmanager
def atomic_dir(final: str | Path) -> Iterator[Path]:
    """Build a folder's contents in a temporary sibling; on success it replaces ``final``.

    On any exception the temporary folder is removed and ``final`` is left as it was.
    """
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent))
    os.chmod(tmp, _default_file_mode() | 0o111 & ~_umask())  # mkdtemp creates 0700
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if final.exists():
        old = final.with_name(f".{final.name}.old-{os.getpid()}")
        os.replace(final, old)
    os.replace(tmp, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextmanager
def staged_outputs(final: str | Path, *, command: str = "outputs",
                   last: Sequence[str] | None = None) -> Iterator[Path]:
    """Stage a command's outputs beside ``final``, then move them into ``final`` at once.

    Unlike :func:`atomic_dir`, other files already in ``final`` (other commands' outputs in a
    shared ``out/<site>/``) are kept: each staged entry replaces only its namesake. On any
    exception nothing in ``final`` changes. The staging folder is a hidden sibling (``final``
    may be a recording folder that readers scan recursively); see :class:`OutputSet`.
    """
    with OutputSet(final, command, last=last, beside=True) as outputs:
        yield outputs.path


STAGING_PREFIX = ".staging-"
"""Hidden staging folders are named ``.staging-<command>-<pid>-<random>``."""
STALE_STAGING_AGE_S = 24 * 3600.0
"""A staging folder older than this [s] is a killed run's, whatever its pid."""
REPORT_SUFFIXES = ("report.json", "metadata.json")
"""Default "report" of an output set: the entries moved in last (their presence means done)."""
_STAGING_RE = re.compile(r"^\.staging-(?P<command>[A-Za-z0-9_]+)-(?P<pid>\d+)-[A-Za-z0-9_]+$")
_USER_WRITE_ERRNOS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EROFS,
                                errno.EACCES, errno.EPERM})


class OutputWriteError(UserInputError):
    """An output set could not be written (disk full, file too large, read-only folder)."""


class OutputSet:
    """A command's whole output set, written into a hidden staging folder and swapped in at once.

    ::

        with OutputSet(site_dir, "conflicts", last=["conflicts_report.json"]) as outputs:
            write_everything(outputs.path)     # files and folders, any writer
        paths = outputs.final(staged_path)     # where a staged file now is

    * staging: ``<folder>/.staging-<command>-<pid>-<random>/new/`` (``beside=True``: a hidden
      sibling of ``folder`` instead, for folders that readers scan recursively);
    * commit (on leaving the block without an exception): the previous report(s) named in
      ``last`` are removed first, every other staged entry replaces its namesake (folders
      whole; other files in ``folder`` are kept), then the report(s) appear, last; names in
      ``stale`` that the new set does not have are removed (files of an earlier, larger set).
      Ctrl-C during the swap (a few renames) is deferred until it is done;
    * failure (any exception, Ctrl-C): the staging folder is removed, ``folder`` is untouched.
      An ``OSError`` of writing (disk full, file too large, read-only), or any failure while
      the disk is full or a staged file reached the file size limit (:func:`out_of_space`: an
      external tool or a C++ library that reports no errno), becomes :class:`OutputWriteError`
      naming ``folder`` and the reason (CLI exit 2);
    * clean-up: staging folders of killed runs (pid no longer alive, or older than
      :data:`STALE_STAGING_AGE_S`) found beside a new one are removed.

    ``last`` default: staged names ending in one of :data:`REPORT_SUFFIXES`.
    """

    def __init__(self, folder: str | Path, command: str, *, last: Sequence[str] | None = None,
                 stale: Sequence[str] = (), beside: bool = False):
        self.folder = Path(folder)
        self.command = re.sub(r"[^A-Za-z0-9_]", "_", command)
        self.last = None if last is None else tuple(last)
        self.stale = tuple(stale)
        self.parent = self.folder.parent if beside else self.folder
        self.root: Path | None = None
        self.committed: dict[str, Path] = {}

    @property
    def path(self) -> Path:
        """The staging folder to write the new output set into."""
        if self.root is None:
            raise RuntimeError("OutputSet.path is only available inside its with-block")
        return self.root / "new"

    def final(self, staged: str | Path) -> Path:
        """Where a path under :attr:`path` lives once the set is committed."""
        return self.folder / Path(staged).relative_to(self.path)

    def __enter__(self) -> OutputSet:
        self.parent.mkdir(parents=True, exist_ok=True)
        remove_stale_staging(self.parent)
        tag = f"{STAGING_PREFIX}{self.command}-{os.getpid()}-"
        self.root = Path(tempfile.mkdtemp(prefix=tag, dir=self.parent))
        os.chmod(self.root, 0o777 & ~_umask())  # mkdtemp creates 0700
        self.path.mkdir()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        assert self.root is not None
        try:
            if exc is None:
                self.commit()
                return
            reason = None
            if isinstance(exc, OSError) and self._is_write_error(exc):
                reason = exc.strerror or str(exc)
            elif isinstance(exc, Exception):  # a tool or library that failed to write
                reason = out_of_space(self.root)
            if reason:
                raise OutputWriteError(
                    f"{display_path(self.folder)}: cannot write the {self.command} outputs: "
                    f"{reason}; the previous outputs are unchanged"
                ) from exc
        finally:
            shutil.rmtree(self.root, ignore_errors=True)

    def _is_write_error(self, exc: OSError) -> bool:
        """A disk-full/too-large/read-only error of writing into the staging folder."""
        if exc.errno not in _USER_WRITE_ERRNOS:
            return False
        if exc.filename is None:
            return True
        assert self.root is not None
        try:
            Path(exc.filename).resolve().relative_to(self.root.resolve())
        except ValueError:
            return False
        return True

    def commit(self) -> dict[str, Path]:
        """Swap the staged entries into :attr:`folder` (reports last); name → final path."""
        with _interrupts_deferred():
            self.folder.mkdir(parents=True, exist_ok=True)
            entries = sorted(self.path.iterdir())
            last = [e for e in entries if self._is_last(e.name)]
            first = [e for e in entries if not self._is_last(e.name)]
            for entry in last:  # a report of the previous set no longer vouches for it
                self._set_aside(self.folder / entry.name)
            names = {e.name for e in entries}
            for pattern in self.stale:
                for old in self.folder.glob(pattern):
                    if old.name not in names:
                        self._set_aside(old)
            for entry in first + last:
                target = self.folder / entry.name
                if target.is_dir() or entry.is_dir():
                    self._set_aside(target)
                os.replace(entry, target)
                self.committed[entry.name] = target
        return dict(self.committed)

    def _is_last(self, name: str) -> bool:
        return name in self.last if self.last is not None else name.endswith(REPORT_SUFFIXES)

    def _set_aside(self, target: Path) -> None:
        """Move an entry of the previous set into the staging folder (removed with it)."""
        if not (target.exists() or target.is_symlink()):
            return
        assert self.root is not None
        trash = self.root / "old"
        trash.mkdir(exist_ok=True)
        os.replace(target, trash / target.name)


LOW_SPACE_BYTES = 1 << 20
"""Free space [bytes] below which a failed write is taken for a full disk."""


def out_of_space(folder: Path) -> str | None:
    """Why writing into ``folder`` may have failed for want of space, else None.

    For errors that do not carry an errno (an external tool, a C++ library): the disk holding
    ``folder`` is (nearly) full, or a file in it reached the process's file size limit
    (``ulimit -f``).
    """
    try:
        st = os.statvfs(folder)
    except OSError:
        return None
    free = (st.f_bfree if os.geteuid() == 0 else st.f_bavail) * st.f_frsize
    if free < LOW_SPACE_BYTES:
        return os.strerror(errno.ENOSPC)
    limit = resource.getrlimit(resource.RLIMIT_FSIZE)[0]
    if limit != resource.RLIM_INFINITY:
        sizes = (p.stat().st_size for p in folder.rglob("*") if p.is_file())
        if any(size >= limit for size in sizes):
            return f"{os.strerror(errno.EFBIG)} (the file size limit, ulimit -f, is {limit} bytes)"
    return None


def remove_stale_staging(parent: str | Path, *, max_age_s: float = STALE_STAGING_AGE_S) -> list[Path]:
    """Remove the staging folders of killed runs in ``parent`` (see :class:`OutputSet`)."""
    removed: list[Path] = []
    try:
        entries = list(Path(parent).iterdir())
    except OSError:
        return removed
    now = time.time()
    for entry in entries:
        match = _STAGING_RE.match(entry.name)
        if not match or not entry.is_dir():
            continue
        pid = int(match["pid"])
        try:
            age = now - entry.stat().st_mtime
        except OSError:
            continue
        if pid == os.getpid() and age <= max_age_s:
            continue
        if age > max_age_s or not _pid_alive(pid):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


@contextmanager
def _interrupts_deferred() -> Iterator[None]:
    """Hold SIGINT/SIGTERM back while a few renames finish (main thread only)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    caught: list[int] = []
    previous = {sig: signal.signal(sig, lambda signum, _frame: caught.append(signum))
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
        if caught:
            signal.raise_signal(caught[0])


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()
