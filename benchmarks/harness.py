"""Shared benchmark harness: alternate the compared sides, repeat, summarise, print JSON.

Every benchmark in this folder compares named *sides* (the package against a baseline a user
would write instead). A fair comparison on a shared, noisy machine needs the sides measured
**alternately** (A B, then B A, … so a load spike hits both), **repeated** (≥ 5 rounds), and
reported as **best and median of each side and of their ratio** — the ratio is the only figure
that travels between machines. This module does that once for all benchmarks:

    from harness import Bench

    bench = Bench("conflicts", target={"shapely/numpy": 20.0})
    timings = bench.alternate({"numpy": run_numpy, "shapely": run_shapely}, repeats=5)
    bench.print(timings, extra={...})           # JSON on stdout, exit code from the verdict

A *side* is a zero-argument callable. The harness times each call with ``time.perf_counter``,
unless the side returns :class:`Seconds` — the time it measured itself (e.g. a child process's
wall time, or the median step time of a block of lock-stepped steps). Any other return value
(the side's result) is ignored.

Ratios are named ``"<other>/<reference>"`` = other's time / reference's time, so a ratio > 1
means the reference (the first side, normally the package) is that many times **faster**. Three
ratios per pair of sides: ``best`` (best / best), ``median`` (median / median) and
``median_of_pairs`` (median over rounds of the ratio within a round — the least noisy, since both
sides of a round ran back to back). The verdict of a ratio target is judged on
``median_of_pairs``.

The JSON also carries the machine (CPU count, platform), the load average before and after the
measurements, and the versions of SUMO, Python, numpy and polars.
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any


class Seconds(float):
    """A duration [s] a side measured itself (return it from the side's callable)."""


Side = Callable[[], object]


def versions() -> dict[str, str | None]:
    """Versions of the tools the figures depend on (None when a tool is missing)."""
    out: dict[str, str | None] = {"python": platform.python_version()}
    for module in ("numpy", "polars", "pandas", "msgpack"):
        try:
            mod = __import__(module)
            version = getattr(mod, "__version__", None) or getattr(mod, "version", None)
            out[module] = ".".join(map(str, version)) if isinstance(version, tuple) else version
        except ImportError:
            out[module] = None
    try:
        import sumolib  # noqa: PLC0415 - optional for a benchmark that needs no SUMO

        first = subprocess.run([sumolib.checkBinary("sumo"), "--version"], capture_output=True,
                               text=True, timeout=30).stdout.splitlines()
        out["sumo"] = first[0].strip() if first else None
    except (ImportError, OSError, subprocess.SubprocessError):
        out["sumo"] = None
    return out


def machine() -> dict[str, Any]:
    """CPU count and platform of this machine."""
    return {"cpus": os.cpu_count(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine()}


def summarise(seconds: list[float]) -> dict[str, Any]:
    """Best, median, worst and all samples of one side [s]."""
    return {"best_s": min(seconds), "median_s": statistics.median(seconds),
            "worst_s": max(seconds), "samples_s": [round(s, 6) for s in seconds]}


def ratios(times: Mapping[str, list[float]], reference: str) -> dict[str, dict[str, float]]:
    """``"<other>/<reference>"`` → best, median and median-of-pairs of other's / reference's time."""
    ref = times[reference]
    out = {}
    for name, samples in times.items():
        if name == reference:
            continue
        pairs = [o / r for o, r in zip(samples, ref) if r > 0]
        out[f"{name}/{reference}"] = {
            "best": min(samples) / min(ref),
            "median": statistics.median(samples) / statistics.median(ref),
            "median_of_pairs": statistics.median(pairs) if pairs else float("nan"),
        }
    return out


class Bench:
    """One benchmark's measurements and its JSON summary.

    ``target``: ratio name (``"<other>/<reference>"``) → minimum ``median_of_pairs`` for a pass.
    The load average is taken when the object is created and when :meth:`summary` is called.
    """

    def __init__(self, name: str, *, target: Mapping[str, float] | None = None):
        self.name = name
        self.target = dict(target or {})
        self.load_before = list(os.getloadavg())
        self.started = time.time()

    def alternate(self, sides: Mapping[str, Side], *, repeats: int = 5,
                  warmup: int = 0) -> dict[str, list[float]]:
        """Run every side ``warmup`` rounds untimed, then ``repeats`` rounds alternately.

        The order inside a round is reversed every other round (A B, B A, …). Returns each
        side's samples [s] in side order; the first side is the reference of :func:`ratios`.
        """
        if repeats < 1:
            raise ValueError("repeats must be ≥ 1")
        names = list(sides)
        for _ in range(warmup):
            for name in names:
                sides[name]()
        times: dict[str, list[float]] = {name: [] for name in names}
        for k in range(repeats):
            for name in (names if k % 2 == 0 else names[::-1]):
                t0 = time.perf_counter()
                measured = sides[name]()
                elapsed = time.perf_counter() - t0
                times[name].append(float(measured) if isinstance(measured, Seconds) else elapsed)
        return times

    def result(self, times: Mapping[str, list[float]], reference: str | None = None) -> dict:
        """Per-side summaries and ratios against ``reference`` (default: the first side)."""
        reference = reference or next(iter(times))
        return {"reference": reference, "repeats": len(times[reference]),
                "sides": {name: summarise(samples) for name, samples in times.items()},
                "ratios": ratios(times, reference)}

    def verdict(self, results: Mapping[str, dict]) -> dict[str, Any]:
        """Each target ratio's ``median_of_pairs`` against its minimum, found in any result."""
        out: dict[str, Any] = {}
        for key, minimum in self.target.items():
            found = [r["ratios"][key] for r in results.values()
                     if isinstance(r, dict) and key in r.get("ratios", {})]
            value = found[0]["median_of_pairs"] if found else None
            out[key] = {"minimum": minimum, "median_of_pairs": value,
                        "met": value is not None and value >= minimum}
        return out

    def summary(self, results: Mapping[str, dict], extra: Mapping[str, Any] | None = None) -> dict:
        """The benchmark's JSON document: results, verdict, machine, load, versions, extras."""
        verdict = self.verdict(results)
        return {
            "benchmark": self.name,
            "results": dict(results),
            "verdict": verdict,
            "passed": all(v["met"] for v in verdict.values()),
            "machine": machine(),
            "load_average_before": self.load_before,
            "load_average_after": list(os.getloadavg()),
            "wall_s": time.time() - self.started,
            "versions": versions(),
            **dict(extra or {}),
        }

    def print(self, results: Mapping[str, dict], extra: Mapping[str, Any] | None = None) -> int:
        """Print the summary as JSON on stdout; returns the exit code (0 pass, 1 target missed)."""
        doc = self.summary(results, extra)
        json.dump(doc, sys.stdout, indent=2, sort_keys=True, default=_json_default)
        sys.stdout.write("\n")
        return 0 if doc["passed"] else 1


def _json_default(obj: Any) -> Any:
    """numpy scalars and arrays, paths → JSON."""
    if hasattr(obj, "tolist"):
        return obj.tolist()
    return str(obj)
