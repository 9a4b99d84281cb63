"""Bounded decompression of user files (``.gz``, ``.bz2``, ``.xz``): no decompression bomb.

A 2 MB gzip can expand to gigabytes. Every compressed input is therefore read through this module,
in chunks (:data:`CHUNK_BYTES`), and refused with :class:`DecompressionLimitError` (a
:class:`~citysim_twin.errors.UserInputError`, exit 2) as soon as its decompressed size passes
:meth:`DecompressionLimits.allowed_bytes` of its compressed size::

    allowed = min(max_bytes, max(floor_bytes, max_ratio * compressed size))

Defaults: ``max_bytes`` 4 GiB, ``max_ratio`` 20 (CitySim CSV compresses about 3:1, OSM XML
about 10:1), ``floor_bytes`` 64 MiB (any file may expand that far). The two environment
variables ``CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES`` (a byte count) and
``CITYSIM_TWIN_MAX_DECOMPRESSED_RATIO`` override ``max_bytes`` and ``max_ratio``; callers can
pass their own :class:`DecompressionLimits` too. Damaged data (truncated stream, bad CRC, not
compressed at all) is a :class:`UserInputError` naming the file, never an ``OSError``.

API: :func:`open_bounded` (a streaming binary reader), :func:`read_bounded` (the whole content
as bytes, for parsers that need one buffer) and :func:`copy_bounded` (stream into a file).
"""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import os
import zlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from citysim_twin.errors import UserInputError, display_path

MAX_BYTES_ENV = "CITYSIM_TWIN_MAX_DECOMPRESSED_BYTES"
MAX_RATIO_ENV = "CITYSIM_TWIN_MAX_DECOMPRESSED_RATIO"
DEFAULT_MAX_BYTES = 4 * 1024**3
"""Absolute cap on one file's decompressed size [bytes]."""
DEFAULT_MAX_RATIO = 20.0
"""Cap on decompressed / compressed size (real CitySim CSV: about 3)."""
DEFAULT_FLOOR_BYTES = 64 * 1024**2
"""Every file may expand to this many bytes whatever its ratio (small, regular files)."""
CHUNK_BYTES = 1 << 20
"""Decompressed bytes produced per step."""

_OPENERS: dict[str, Callable[[str], io.BufferedIOBase]] = {
    ".gz": lambda p: gzip.GzipFile(p, "rb"),
    ".bz2": lambda p: bz2.BZ2File(p, "rb"),
    ".xz": lambda p: lzma.LZMAFile(p, "rb"),
}
COMPRESSED_SUFFIXES: tuple[str, ...] = tuple(_OPENERS)
"""File name endings read through a decompressor."""
_DAMAGED = (OSError, EOFError, zlib.error, lzma.LZMAError, ValueError)
"""What the decompressors raise on a truncated, corrupt or not-compressed stream."""


class DecompressionLimitError(UserInputError):
    """A compressed file expands past its :class:`DecompressionLimits` (a decompression bomb)."""


def _env_number(environ: Mapping[str, str], name: str, default: float) -> float:
    text = environ.get(name, "").strip()
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise UserInputError(f"environment variable {name}={text!r}: expected a positive number")
    return value


@dataclass(frozen=True)
class DecompressionLimits:
    """How far one compressed file may expand (see the module docstring)."""

    max_bytes: int = DEFAULT_MAX_BYTES
    max_ratio: float = DEFAULT_MAX_RATIO
    floor_bytes: int = DEFAULT_FLOOR_BYTES

    @classmethod
    def from_env(cls, environ: Mapping[str, str] | None = None) -> DecompressionLimits:
        """Defaults overridden by :data:`MAX_BYTES_ENV` and :data:`MAX_RATIO_ENV`."""
        env = os.environ if environ is None else environ
        return cls(max_bytes=int(_env_number(env, MAX_BYTES_ENV, DEFAULT_MAX_BYTES)),
                   max_ratio=_env_number(env, MAX_RATIO_ENV, DEFAULT_MAX_RATIO))

    def allowed_bytes(self, compressed_bytes: int) -> int:
        """Largest decompressed size [bytes] accepted for a file of ``compressed_bytes``."""
        by_ratio = max(self.floor_bytes, int(self.max_ratio * compressed_bytes))
        return min(self.max_bytes, by_ratio)


def is_compressed(path: str | Path) -> bool:
    """Whether ``path``'s name ends in one of :data:`COMPRESSED_SUFFIXES`."""
    return Path(path).suffix in _OPENERS


class BoundedReader(io.RawIOBase):
    """A compressed file read as its decompressed bytes, refused past ``allowed`` bytes.

    Raises :class:`DecompressionLimitError` when the limit is passed and
    :class:`UserInputError` when the stream is damaged, both naming the file.
    """

    def __init__(self, path: Path, limits: DecompressionLimits):
        super().__init__()
        self.path = path
        self.source = display_path(path)
        self._inner: io.BufferedIOBase | None = None
        try:
            compressed = path.stat().st_size
            self._inner = _OPENERS[path.suffix](str(path))
        except OSError as exc:
            raise UserInputError(f"{self.source}: cannot read: {exc.strerror or exc}") from None
        self.allowed = limits.allowed_bytes(compressed)
        self._limits = limits
        self._compressed = compressed
        self.produced = 0
        """Decompressed bytes returned so far."""

    def readable(self) -> bool:
        return True

    def readinto(self, buffer) -> int:  # buffer: any writable bytes-like object
        view = memoryview(buffer).cast("B")
        want = min(len(view), CHUNK_BYTES, self.allowed + 1 - self.produced)
        assert self._inner is not None  # set by __init__ or raised there
        try:
            data = self._inner.read(want)  # want >= 1: produced <= allowed here
        except _DAMAGED as exc:
            raise UserInputError(f"{self.source}: damaged {self.path.suffix} data: {exc}") from None
        n = len(data)
        view[:n] = data
        self.produced += n
        if self.produced > self.allowed:
            raise DecompressionLimitError(
                f"{self.source}: expands past {self.allowed} bytes ({self._compressed} bytes "
                f"compressed; limits: ratio {self._limits.max_ratio:g}, at most "
                f"{self._limits.max_bytes} bytes; set {MAX_BYTES_ENV} / {MAX_RATIO_ENV} to "
                "raise them): refused as a decompression bomb")
        return n

    def close(self) -> None:
        if not self.closed and self._inner is not None:
            self._inner.close()
        super().close()


def open_bounded(path: str | Path, limits: DecompressionLimits | None = None) -> BinaryIO:
    """A buffered binary reader of ``path``'s decompressed content (plain files as they are),
    bounded by ``limits`` (default :meth:`DecompressionLimits.from_env`)."""
    path = Path(path)
    if not is_compressed(path):
        try:
            return open(path, "rb")  # noqa: SIM115 - returned to the caller, who closes it
        except OSError as exc:
            raise UserInputError(f"{display_path(path)}: cannot read: {exc.strerror or exc}") from None
    raw = BoundedReader(path, limits or DecompressionLimits.from_env())
    return io.BufferedReader(raw, CHUNK_BYTES)


def read_bounded(path: str | Path, limits: DecompressionLimits | None = None) -> bytes:
    """The whole decompressed content of ``path``, read in chunks within ``limits``."""
    out = io.BytesIO()
    copy_bounded(path, out, limits)
    return out.getvalue()  # CPython hands over BytesIO's buffer rather than copying it


def copy_bounded(path: str | Path, dest: str | Path | BinaryIO,
                 limits: DecompressionLimits | None = None) -> int:
    """Stream ``path``'s decompressed content into ``dest`` (a path or a binary file) in chunks
    within ``limits``; returns the bytes written. A refused file may leave a partial ``dest``
    path behind: the caller writes into its staging area."""
    with open_bounded(path, limits) as src:
        if isinstance(dest, (str, Path)):
            with open(dest, "wb") as fh:
                return _copy(src, fh)
        return _copy(src, dest)


def _copy(src: BinaryIO, dst: BinaryIO) -> int:
    total = 0
    while chunk := src.read(CHUNK_BYTES):
        dst.write(chunk)
        total += len(chunk)
    return total
