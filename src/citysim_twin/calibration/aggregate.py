"""From per-pair fits to per-class and global parameters, with uncertainty and validation.

* Split: pairs are assigned to train/validation by follower vehicle (all pairs of one vehicle on
  the same side), from a hash of (seed, follower id) — deterministic, independent of order.
* Class and global estimates: the median of the per-pair fitted parameters over the training
  pairs of the class (all training pairs for ``global``), which is robust to the few pairs whose
  weakly identified parameters (decel, desired speed) wander to the bounds.
* Small classes: a class with fewer than ``min_pairs`` usable training pairs takes the estimate
  of its vehicle group (``light`` = car + suv, ``heavy`` = truck + bus, pooled), else ``global``;
  the report names the source of every class's parameters.
* Uncertainty: a seeded bootstrap over the training pairs (``n_boot`` resamples): standard error
  and 2.5/97.5 % percentiles of the median; also the interquartile range of the per-pair values
  (the between-driver spread, not an error).
"""

from __future__ import annotations

import zlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from citysim_twin.calibration.fit import PairFit

GLOBAL = "global"
GROUPS = {"car": "light", "suv": "light", "truck": "heavy", "bus": "heavy"}
"""Vehicle groups pooled for classes with too few pairs (similar dynamics and size)."""


def is_validation(seed: int, follower_id: int, fraction: float) -> bool:
    """Deterministic train/validation assignment of one follower vehicle."""
    h = zlib.crc32(f"{int(seed)}:{int(follower_id)}".encode()) / 2**32
    return h < fraction


@dataclass(frozen=True)
class ParamEstimate:
    """Median of per-pair values with bootstrap uncertainty [unit of the parameter]."""

    value: float
    std_error: float
    ci95: tuple[float, float]
    iqr: tuple[float, float]
    n_pairs: int

    def describe(self) -> dict:
        return {
            "value": self.value, "std_error": self.std_error, "ci95": list(self.ci95),
            "pair_iqr": list(self.iqr), "n_pairs": self.n_pairs,
        }


def estimate(values: Sequence[float] | np.ndarray, *, n_boot: int = 200, seed: int = 0) -> ParamEstimate:
    """Median of ``values`` with a seeded bootstrap of its uncertainty."""
    values = np.asarray(values, float)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(n_boot, len(values)))
    boots = np.median(values[idx], axis=1)
    return ParamEstimate(
        value=float(np.median(values)),
        std_error=float(np.std(boots, ddof=1)) if n_boot > 1 else 0.0,
        ci95=(float(np.percentile(boots, 2.5)), float(np.percentile(boots, 97.5))),
        iqr=(float(np.percentile(values, 25)), float(np.percentile(values, 75))),
        n_pairs=int(len(values)),
    )


def usable(fit: PairFit, max_cost: float) -> bool:
    """A per-pair fit that may enter class estimates (converged, no collision)."""
    return (not fit.collision) and np.isfinite(fit.cost) and fit.cost <= max_cost


def class_estimates(
    fits: list[PairFit], names: tuple[str, ...], *, n_boot: int = 200, seed: int = 0,
    max_cost: float = 1.0, min_pairs: int = 5,
) -> dict[str, dict[str, ParamEstimate]]:
    """``{class or group: {param: estimate}}`` plus ``global`` (any number of pairs); classes and
    groups with fewer than ``min_pairs`` are left out (see :func:`estimate_source`)."""
    good = [f for f in fits if usable(f, max_cost)]
    names_ = {GLOBAL} | {f.follower_class for f in good} | {
        GROUPS[f.follower_class] for f in good if f.follower_class in GROUPS}
    groups = {g: [f for f in good if belongs(f.follower_class, g)] for g in names_}
    out: dict[str, dict[str, ParamEstimate]] = {}
    for k, (cls, group) in enumerate(sorted(groups.items())):
        if len(group) < (1 if cls == GLOBAL else min_pairs):
            continue
        out[cls] = {
            n: estimate([f.params[n] for f in group], n_boot=n_boot, seed=seed + 7919 * k + j)
            for j, n in enumerate(names)
        }
    return out


def belongs(follower_class: str, estimate: str) -> bool:
    """Whether pairs of ``follower_class`` enter the estimate named ``estimate``."""
    return estimate in (GLOBAL, follower_class) or GROUPS.get(follower_class) == estimate


def estimate_source(estimates: dict[str, dict[str, ParamEstimate]], cls: str) -> str:
    """Which estimate serves ``cls``: the class itself, else its group, else ``global``."""
    if cls in estimates:
        return cls
    if GROUPS.get(cls) in estimates:
        return GROUPS[cls]
    return GLOBAL


def params_for(estimates: dict[str, dict[str, ParamEstimate]], cls: str) -> dict[str, float]:
    """Point parameters of ``cls`` (from :func:`estimate_source`)."""
    return {n: e.value for n, e in estimates[estimate_source(estimates, cls)].items()}
