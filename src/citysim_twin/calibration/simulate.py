"""Run a model for one pair and many parameter vectors: numpy surrogate or SUMO-in-the-loop.

``backend="surrogate"`` uses :func:`citysim_twin.calibration.surrogate.simulate_idm` (IDM only,
exact); ``backend="sumo"`` runs the pair in the process's persistent libsumo
(:mod:`citysim_twin.calibration.pair_sim`), one parameter vector per edge. ``"auto"`` picks the surrogate
where it exists.
"""

from __future__ import annotations

import numpy as np

from citysim_twin.calibration.models import ModelSpec
from citysim_twin.calibration.pair_sim import PairRun, get_pair_simulator
from citysim_twin.calibration.pairs import Pair
from citysim_twin.calibration.surrogate import simulate_idm

BACKENDS = ("auto", "surrogate", "sumo")


def resolve_backend(model: ModelSpec, backend: str) -> str:
    """The concrete backend for ``model`` (``auto`` → surrogate when exact, else sumo)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "auto":
        return "surrogate" if model.has_surrogate else "sumo"
    if backend == "surrogate" and not model.has_surrogate:
        raise ValueError(f"model {model.name!r} has no exact surrogate; use the sumo backend")
    return backend


def replay_speeds(pair: Pair) -> np.ndarray:
    """The replayed leader's speed [m/s] at each step, as SUMO drives it (from the positions)."""
    return np.r_[pair.leader_speed[0], np.diff(pair.leader_front) / pair.dt]


def base_types(model: ModelSpec) -> dict[str, tuple[str, dict[str, float]]]:
    """The SUMO base vType of ``model`` (fixed attributes) for the pair simulator."""
    return {f"cal_{model.name}": (model.sumo_model, dict(model.fixed))}


def simulate_pair(
    pair: Pair, model: ModelSpec, X: np.ndarray, backend: str = "auto"
) -> tuple[np.ndarray, np.ndarray]:
    """Follower front position [m] and speed [m/s], shape (T, M), for parameter rows ``X``
    (M, D)."""
    X = np.atleast_2d(np.asarray(X, float))
    backend = resolve_backend(model, backend)
    if backend == "surrogate":
        params = {name: X[:, j] for j, name in enumerate(model.names)} | dict(model.fixed)
        return simulate_idm(
            pair.leader_rear[:, None], replay_speeds(pair)[:, None],
            np.full(len(X), pair.follower_front[0]), np.full(len(X), pair.initial_speed),
            params, pair.dt,
        )
    return simulate_sumo_batch([(pair, X)], model)[0]


def simulate_sumo_batch(
    items: list[tuple[Pair, np.ndarray]], model: ModelSpec
) -> list[tuple[np.ndarray, np.ndarray]]:
    """SUMO-in-the-loop runs of many (pair, parameter rows) items, sharing simulation steps:
    every (pair, candidate) gets its own edge of the process's persistent pair simulator."""
    dts = {p.dt for p, _ in items}
    if len(dts) != 1:
        raise ValueError(f"pairs of one SUMO batch must share the step, got {sorted(dts)}")
    sim = get_pair_simulator(base_types(model), dt=dts.pop())
    runs = [
        PairRun(
            leader_front=pair.leader_front, leader_speed0=float(pair.leader_speed[0]),
            leader_length=pair.leader_length, follower_front0=float(pair.follower_front[0]),
            follower_speed0=pair.initial_speed, follower_length=pair.follower_length,
            base_type=f"cal_{model.name}",
            attrs={name: float(x[j]) for j, name in enumerate(model.names)},
        )
        for pair, X in items
        for x in np.atleast_2d(X)
    ]
    out = sim.run(runs)
    result, k = [], 0
    for _pair, X in items:
        n = len(np.atleast_2d(X))
        chunk = out[k : k + n]
        result.append((np.stack([x for x, _ in chunk], axis=1),
                       np.stack([v for _, v in chunk], axis=1)))
        k += n
    return result
