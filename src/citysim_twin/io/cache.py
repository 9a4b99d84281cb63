"""Parquet cache of parsed trajectory files: ``<cache_dir>/tracks/<key>.parquet``.

The key is a SHA-256 over the reader's :data:`CACHE_VERSION`, the canonical
:data:`~citysim_twin.tracks.SCHEMA_VERSION`, the caller's parameters (site settings, lane file
fingerprint) and a **fingerprint of the source file**. Hashing every byte of a 500 MB CSV costs
about a second, more than the whole cached read is allowed, so the fingerprint is
*size + mtime_ns + SHA-256 of sampled content* (the first and last MiB and 14 evenly spaced 64 KiB
blocks). Any edit through normal tools changes mtime, so it invalidates the entry; an edit that
keeps size and mtime and avoids every sampled block is not detected (then delete the cache
folder, or pass ``use_cache=False``).

Entries are written atomically (temp file + rename); a damaged entry is ignored and rewritten.
JSON-able metadata (the file's read report) travels in the Parquet schema metadata.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from citysim_twin.fileio import atomic_write_bytes, to_jsonable
from citysim_twin.paths import cache_dir
from citysim_twin.tracks import SCHEMA_VERSION

log = logging.getLogger(__name__)

CACHE_VERSION = 5
"""Bump when the reader's output for the same input changes."""
_META_KEY = b"citysim_twin"
_EDGE = 1 << 20
_BLOCK = 1 << 16
_N_BLOCKS = 14


def tracks_cache_dir() -> Path:
    """Folder of cached track tables."""
    return cache_dir() / "tracks"


def file_fingerprint(path: str | Path) -> str:
    """Cheap content fingerprint: size, mtime_ns and a SHA-256 of sampled blocks (see module)."""
    path = Path(path)
    st = path.stat()
    h = hashlib.sha256(f"{st.st_size}:{st.st_mtime_ns}".encode())
    with open(path, "rb") as fh:
        if st.st_size <= 2 * _EDGE + _N_BLOCKS * _BLOCK:
            h.update(fh.read())
        else:
            h.update(fh.read(_EDGE))
            step = (st.st_size - 2 * _EDGE) // (_N_BLOCKS + 1)
            for i in range(1, _N_BLOCKS + 1):
                fh.seek(_EDGE + i * step)
                h.update(fh.read(_BLOCK))
            fh.seek(st.st_size - _EDGE)
            h.update(fh.read(_EDGE))
    return h.hexdigest()


def cache_key(**parts: Any) -> str:
    """Key of a cache entry from JSON-able parts (plus the reader and schema versions)."""
    payload = {"cache_version": CACHE_VERSION, "schema_version": SCHEMA_VERSION, **parts}
    text = json.dumps(to_jsonable(payload), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def load(key: str) -> tuple[pd.DataFrame, dict] | None:
    """The cached table and its metadata, or None when absent or unreadable."""
    path = tracks_cache_dir() / f"{key}.parquet"
    if not path.is_file():
        return None
    try:
        table = pq.ParquetFile(path).read()  # no dataset discovery: faster for one file
        meta = json.loads((table.schema.metadata or {}).get(_META_KEY, b"{}"))
        # zero-copy: one block per column, Arrow buffers handed over (the table is not reused)
        df = table.to_pandas(split_blocks=True, self_destruct=True)
        del table
    except (OSError, ValueError, pa.ArrowException) as exc:
        log.warning("ignoring damaged cache entry %s (%s)", path, exc)
        return None
    df.attrs.update(meta.get("attrs", {}))
    log.debug("cache hit %s", path)
    return df, meta


def store(key: str, df: pd.DataFrame, meta: dict) -> Path | None:
    """Write a table and its metadata atomically; a failure only logs a warning (None)."""
    path = tracks_cache_dir() / f"{key}.parquet"
    try:
        table = pa.Table.from_pandas(df, preserve_index=False)
        full = {"attrs": dict(df.attrs), **meta}
        text = json.dumps(to_jsonable(full), sort_keys=True)
        table = table.replace_schema_metadata(
            {**(table.schema.metadata or {}), _META_KEY: text.encode()}
        )
        buf = io.BytesIO()
        pq.write_table(table, buf, compression="lz4", use_dictionary=False)
        atomic_write_bytes(path, buf.getvalue())
    except (OSError, ValueError, TypeError, pa.ArrowException) as exc:
        log.warning("could not write cache entry %s (%s)", path, exc)
        return None
    log.debug("cached %s (%d rows, %.1f MB)", path, len(df), os.path.getsize(path) / 1e6)
    return path
