"""Optional native accelerator of the CitySim reader: parsing, ordering, gathering, medians, lanes.

``_fastcsv.c`` (plain C, no Python headers) is compiled on first use with the system C compiler
(``$CC``, else Python's configured compiler, else ``cc``) into the user cache
(``<cache>/native/``, keyed on the source hash and the platform) and loaded through ctypes,
which releases the GIL around each call; parsing and gathers run on one thread per usable core.

Everything here is an accelerator, never a requirement: when no compiler is available, the
compile fails, ``CITYSIM_TWIN_NATIVE=0`` is set, or a file holds anything but plain numbers,
the functions return ``None`` and the reader falls back to polars / pyarrow, which also report
bad cells with their rows and columns. On valid files both paths give identical doubles
(tested). Nothing in this module imports SUMO.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import mmap
import os
import shlex
import subprocess
import sys
import sysconfig
import tempfile
from pathlib import Path

import numpy as np

from citysim_twin import paths

log = logging.getLogger(__name__)

SOURCE = Path(__file__).with_name("_fastcsv.c")
ENV_SWITCH = "CITYSIM_TWIN_NATIVE"
"""Set to ``0`` to disable the native accelerator (polars / pyarrow paths only)."""
COMPILE_TIMEOUT_S = 120.0
MAX_THREADS = 64

_state: dict[str, object] = {}


def _threads() -> int:
    """Worker threads: the cores this process may run on (affinity), at most MAX_THREADS."""
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cores = os.cpu_count() or 1
    return max(1, min(MAX_THREADS, cores))


def _compiler() -> list[str]:
    cc = os.environ.get("CC") or sysconfig.get_config_var("CC") or "cc"
    return shlex.split(cc)


def _library_path(source: bytes) -> Path:
    tag = f"{sys.implementation.cache_tag}-{sysconfig.get_platform()}"
    digest = hashlib.sha256(source + tag.encode()).hexdigest()[:16]
    return paths.cache_dir() / "native" / f"fastcsv-{digest}-{tag}.so"


def _compile(target: Path, source_path: Path) -> None:
    """Compile the accelerator into ``target`` atomically (temp file, then rename)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=target.stem + ".", suffix=".tmp.so", dir=target.parent)
    os.close(fd)
    cmd = _compiler() + ["-O3", "-std=c99", "-shared", "-fPIC", "-pthread",
                         str(source_path), "-o", tmp, "-lm"]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=COMPILE_TIMEOUT_S,
                              check=False)
        if proc.returncode != 0:
            raise OSError(f"{' '.join(cmd)} failed: {proc.stderr.strip()[:500]}")
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    i64p = ctypes.POINTER(ctypes.c_int64)
    i32p = ctypes.POINTER(ctypes.c_int32)
    vpp = ctypes.POINTER(ctypes.c_void_p)
    lib.fcsv_split.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int, i64p, i64p]
    lib.fcsv_split.restype = ctypes.c_int64
    lib.fcsv_parse.argtypes = [ctypes.c_void_p, i64p, i64p, ctypes.c_int64, ctypes.c_int32,
                               i32p, vpp, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                               i64p, i64p]
    lib.fcsv_parse.restype = ctypes.c_int32
    lib.fcsv_gather.argtypes = [vpp, vpp, ctypes.c_int32, i64p, ctypes.c_int64, ctypes.c_int32,
                                ctypes.c_void_p]
    lib.fcsv_gather.restype = None
    lib.fcsv_run_median.argtypes = [ctypes.c_void_p, i64p, ctypes.c_int64, ctypes.c_void_p,
                                    ctypes.c_void_p]
    lib.fcsv_run_median.restype = None
    lib.fcsv_distance.argtypes = [ctypes.c_void_p] * 4 + [ctypes.c_int64, ctypes.c_void_p]
    lib.fcsv_distance.restype = None
    lib.fcsv_count_nonfinite.argtypes = [ctypes.c_void_p, ctypes.c_int64]
    lib.fcsv_count_nonfinite.restype = ctypes.c_int64
    lib.fcsv_count_bad_integers.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_double,
                                            ctypes.c_double]
    lib.fcsv_count_bad_integers.restype = ctypes.c_int64
    lib.fcsv_mark_values.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                     ctypes.c_void_p]
    lib.fcsv_mark_values.restype = None
    lib.fcsv_course_to_heading.argtypes = [ctypes.c_void_p, ctypes.c_int64]
    lib.fcsv_course_to_heading.restype = None
    lib.fcsv_stable_order.argtypes = [ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                      ctypes.c_int64, i64p, i64p]
    lib.fcsv_stable_order.restype = None
    lib.fcsv_raster_lookup.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64,
                                       ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64,
                                       ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p]
    lib.fcsv_raster_lookup.restype = None
    return lib


def library() -> ctypes.CDLL | None:
    """The loaded accelerator, compiling it once if needed; None when unavailable (logged once)."""
    if os.environ.get(ENV_SWITCH, "1").strip().lower() in ("0", "false", "no", "off"):
        return None
    if "lib" in _state:
        return _state["lib"]  # type: ignore[return-value]
    lib = None
    try:
        source = SOURCE.read_bytes()
        target = _library_path(source)
        if not target.is_file():
            _compile(target, SOURCE)
            log.debug("native accelerator compiled: %s", target)
        lib = _bind(ctypes.CDLL(str(target)))
    except (OSError, subprocess.SubprocessError, AttributeError) as exc:
        log.info("native CSV accelerator unavailable (%s); using polars", exc)
    _state["lib"] = lib
    return lib


def available() -> bool:
    """True when the accelerator can be used in this process."""
    return library() is not None


def _ptr(a: np.ndarray, ctype=ctypes.c_int64):
    return a.ctypes.data_as(ctypes.POINTER(ctype))


def _pointers(arrays) -> ctypes.Array:
    return (ctypes.c_void_p * max(1, len(arrays)))(*[a.ctypes.data for a in arrays])


def sample_stride(rows: int, target: int) -> int:
    """Row stride that samples about ``target`` of ``rows`` rows (rows 0, s, 2s, ...)."""
    return max(1, rows // max(1, target))


def read_columns(path: Path, header: list[str], wanted: list[str],
                 integers: dict[str, tuple[float, float]] | None = None,
                 sampled: dict[str, int] | None = None) -> dict[str, np.ndarray] | None:
    """Columns ``wanted`` (header names) of an uncompressed CSV as float64 arrays.

    ``header`` is the file's first line split on commas; ``integers`` maps wanted names whose
    values must be integers to their allowed range ``(lo, hi)``; ``sampled`` maps names to a
    target count: only rows 0, s, 2s, ... are kept (``s = sample_stride(rows, target)``), every
    cell is still checked. Every returned value is finite and every integer column valid.
    Returns None (the caller falls back to a reader that reports each problem) when the
    accelerator is unavailable or any row or wanted cell does not pass.
    """
    lib = library()
    if lib is None:
        return None
    index = {name: i for i, name in enumerate(header)}
    if len(index) != len(header) or any(w not in index for w in wanted):
        return None
    slot = np.full(len(header), -1, np.int32)
    integral = np.zeros(max(1, len(wanted)), np.uint8)
    lo, hi = np.full(len(integral), -np.inf), np.full(len(integral), np.inf)
    for k, name in enumerate(wanted):
        slot[index[name]] = k
        if integers and name in integers:
            integral[k] = 1
            lo[k], hi[k] = integers[name]
    with open(path, "rb") as fh:
        if os.fstat(fh.fileno()).st_size == 0:
            return None
        with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            first = mm.find(b"\n")
            if first < 0:
                return {name: np.zeros(0) for name in wanted}
            view = np.frombuffer(mm, np.uint8)
            base = view[first + 1:]
            try:
                bounds = np.zeros(MAX_THREADS + 1, np.int64)
                counts = np.zeros(MAX_THREADS, np.int64)
                address = base.ctypes.data if len(base) else view.ctypes.data
                n_chunks = lib.fcsv_split(address, len(base), _threads(), _ptr(bounds), _ptr(counts))
                rows = int(counts[:n_chunks].sum())
                stride = np.ones(len(integral), np.int64)
                for k, name in enumerate(wanted):
                    if sampled and name in sampled:
                        stride[k] = sample_stride(rows, sampled[name])
                out = [np.empty(-(-rows // int(stride[k])), np.float64) for k in range(len(wanted))]
                err = np.zeros(2, np.int64)
                code = lib.fcsv_parse(address, _ptr(bounds), _ptr(counts), n_chunks, len(header),
                                      _ptr(slot, ctypes.c_int32), _pointers(out),
                                      integral.ctypes.data, lo.ctypes.data, hi.ctypes.data,
                                      _ptr(stride), _ptr(err))
            finally:
                del view, base  # the map can only close once no array points into it
    if code != 0:
        log.debug("%s: native parser stopped at data row %d, field %d (code %d); falling back",
                  path, err[0] + 1, err[1], code)
        return None
    return dict(zip(wanted, out))


def gather(arrays: list[np.ndarray], index: np.ndarray, *, reuse: bool = False,
           scale: list[float] | None = None) -> list[np.ndarray] | None:
    """``[a[index] * k for a, k in zip(arrays, scale)]`` on all cores (float64 arrays, int64
    index in range; ``scale`` default 1: a plain gather; the products are numpy's, bit for bit).

    ``reuse=True`` (``index`` a permutation, arrays writable and of its length) recycles the
    inputs' memory: each result lands in the buffer freed by the previous column, so the whole
    gather needs one extra array instead of one per column. The inputs are clobbered.
    """
    lib = library()
    if lib is None or any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays):
        return None
    index = np.ascontiguousarray(index, np.int64)
    factors = np.asarray(scale if scale is not None else [1.0] * len(arrays), np.float64)
    n = len(index)
    if reuse and all(a.flags.writeable and len(a) == n for a in arrays):
        out, spare = [], np.empty(n, np.float64)
        for a, k in zip(arrays, factors, strict=True):
            one = np.array([k])
            lib.fcsv_gather(_pointers([a]), _pointers([spare]), 1, _ptr(index), n, _threads(),
                            one.ctypes.data)
            out.append(spare)
            spare = a
        return out
    out = [np.empty(n, np.float64) for _ in arrays]
    lib.fcsv_gather(_pointers(arrays), _pointers(out), len(arrays), _ptr(index), n, _threads(),
                    factors.ctypes.data)
    return out


def run_median(values: np.ndarray, starts: np.ndarray, *, consume: bool = False
               ) -> np.ndarray | None:
    """Median of each run ``values[starts[g]:starts[g+1]]`` (last run to the end), per row.

    Values must be finite float64; even-sized runs give the mean of the two middle values.
    ``consume=True`` computes in place: ``values`` (a writable float64 array) is overwritten
    and returned, with no new memory.
    """
    lib = library()
    if lib is None:
        return None
    if consume and values.dtype == np.float64 and values.flags.c_contiguous \
            and values.flags.writeable:
        out = scratch = values
    else:
        values = np.ascontiguousarray(values, np.float64)
        out, scratch = np.empty_like(values), np.empty_like(values)
    bounds = np.ascontiguousarray(np.r_[starts, len(values)], np.int64)
    lib.fcsv_run_median(values.ctypes.data, _ptr(bounds), len(bounds) - 1, out.ctypes.data,
                        scratch.ctypes.data)
    return out


def distance(ax: np.ndarray, ay: np.ndarray, bx: np.ndarray, by: np.ndarray
             ) -> np.ndarray | None:
    """Point-to-point distance ``sqrt(dx² + dy²)`` of float64 arrays [same unit], without
    temporaries."""
    lib = library()
    arrays = (ax, ay, bx, by)
    if lib is None or any(a.dtype != np.float64 or not a.flags.c_contiguous for a in arrays):
        return None
    out = np.empty(len(ax), np.float64)
    lib.fcsv_distance(*(a.ctypes.data for a in arrays), len(ax), out.ctypes.data)
    return out


MAX_ORDER_RANGE = 1 << 26
"""Largest key range [ids] sorted by counting (64 bit counters: 512 MB); wider ranges: numpy."""


def stable_order(keys: np.ndarray) -> np.ndarray | None:
    """``np.argsort(keys, kind="stable")`` of finite integer-valued float64 keys, in O(n)."""
    lib = library()
    if lib is None or len(keys) == 0:
        return None
    keys = np.ascontiguousarray(keys, np.float64)
    lo, hi = int(keys.min()), int(keys.max())
    if hi - lo >= MAX_ORDER_RANGE or hi - lo > 8 * len(keys) + 1024:
        return None
    order = np.empty(len(keys), np.int64)
    count = np.empty(hi - lo + 2, np.int64)
    lib.fcsv_stable_order(keys.ctypes.data, len(keys), lo, hi, _ptr(order), _ptr(count))
    return order


def raster_lookup(X: np.ndarray, Y: np.ndarray, labels: np.ndarray, x0: int, y0: int
                  ) -> np.ndarray | None:
    """``labels[trunc(Y) - y0, trunc(X) - x0]`` as int32, −1 outside or for non-finite input."""
    lib = library()
    if lib is None or labels.dtype != np.int16 or labels.ndim != 2:
        return None
    X = np.ascontiguousarray(X, np.float64)
    Y = np.ascontiguousarray(Y, np.float64)
    labels = np.ascontiguousarray(labels)
    out = np.empty(X.shape, np.int32)
    lib.fcsv_raster_lookup(X.ctypes.data, Y.ctypes.data, X.size, labels.ctypes.data,
                           labels.shape[0], labels.shape[1], x0, y0, out.ctypes.data)
    return out


def _float64(a: np.ndarray) -> bool:
    return a.dtype == np.float64 and a.flags.c_contiguous


def all_finite(a: np.ndarray) -> bool | None:
    """True when every value is finite (one pass, no temporaries); None: not available."""
    lib = library()
    if lib is None or not _float64(a):
        return None
    return lib.fcsv_count_nonfinite(a.ctypes.data, len(a)) == 0


def all_integers_within(a: np.ndarray, lo: float, hi: float) -> bool | None:
    """True when every finite value is an integer in [lo, hi]; None: not available."""
    lib = library()
    if lib is None or not _float64(a):
        return None
    return lib.fcsv_count_bad_integers(a.ctypes.data, len(a), float(lo), float(hi)) == 0


def distinct_small_integers(a: np.ndarray, high: int = 1 << 20) -> list[int] | None:
    """Sorted distinct integer values 0..high of ``a`` (negatives ignored); None when a value
    exceeds ``high`` or the accelerator is unavailable."""
    lib = library()
    if lib is None or not _float64(a) or (len(a) and np.nanmax(a) > high):
        return None
    seen = np.zeros(high + 1, np.uint8)
    lib.fcsv_mark_values(a.ctypes.data, len(a), high, seen.ctypes.data)
    return np.flatnonzero(seen).tolist()


def course_to_heading_inplace(a: np.ndarray) -> bool:
    """:func:`citysim_twin.geo.course_to_heading` in place, in one pass; False: not done."""
    lib = library()
    if lib is None or not _float64(a) or not a.flags.writeable:
        return False
    lib.fcsv_course_to_heading(a.ctypes.data, len(a))
    return True
