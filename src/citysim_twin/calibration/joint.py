"""Joint fits: one parameter set for many pairs at once (a vehicle class, or all pairs).

Where the class estimates of :mod:`citysim_twin.calibration.aggregate` summarise the per-pair
optima (robust, close to the drivers' typical parameters), a joint fit minimises the mean
objective over the group's training pairs directly — the single set that reproduces the group
best. It runs differential evolution seeded with the class medians (``x0``), each population
evaluated for all pairs in one vectorised surrogate call; groups are capped at ``max_pairs``
(a seeded subset) to bound the cost. Surrogate models only (SUMO-in-the-loop would take hours).
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass

import numpy as np

from citysim_twin.calibration.fit import DESettings, evaluate_batch
from citysim_twin.calibration.models import ModelSpec
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.pairs import Pair


@dataclass(frozen=True)
class JointSettings:
    """Budget of a joint fit."""

    max_pairs: int = 40
    de: DESettings = DESettings(popsize=8, maxiter=40, tol=0.01)


def mean_cost(pairs: list[Pair], model: ModelSpec, objective: Objective,
              X: np.ndarray) -> np.ndarray:
    """Mean objective over ``pairs`` for each parameter row of ``X`` (S, D)."""
    parts = evaluate_batch([(p, X) for p in pairs], model, objective, "surrogate")
    return np.mean([pt["cost"] for pt in parts], axis=0)


def fit_jointly(
    pairs: list[Pair], model: ModelSpec, objective: Objective, *, seed: int,
    start: dict[str, float] | None = None, settings: JointSettings = JointSettings(),
) -> tuple[dict[str, float], float, int]:
    """One parameter set for all ``pairs``: (params, mean objective, pairs used)."""
    if len(pairs) > settings.max_pairs:
        ranked = sorted(pairs, key=lambda p: hashlib.sha256(f"{seed}:{p.pair_id}".encode())
                        .digest())
        pairs = sorted(ranked[: settings.max_pairs], key=lambda p: p.pair_id)
    x0 = None
    if start is not None:
        lo, hi = np.array(model.bounds).T
        x0 = np.clip([start[n] for n in model.names], lo, hi)
    de = settings.de

    def cost(Xt: np.ndarray) -> np.ndarray:  # scipy passes (D, S)
        return mean_cost(pairs, model, objective, np.ascontiguousarray(np.atleast_2d(Xt.T)))

    from scipy.optimize import differential_evolution  # noqa: PLC0415 (scipy.optimize: ~0.5 s of CLI start-up)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res = differential_evolution(
            cost, model.bounds, seed=seed, popsize=de.popsize, maxiter=de.maxiter, tol=de.tol,
            mutation=de.mutation, recombination=de.recombination, init="latinhypercube",
            polish=False, updating="deferred", vectorized=True, x0=x0,
        )
    return {n: float(v) for n, v in zip(model.names, res.x)}, float(res.fun), len(pairs)
