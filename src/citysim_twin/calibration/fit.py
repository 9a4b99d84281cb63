"""Per-pair calibration: scipy differential evolution on one pair, with a fixed seed.

The whole population is evaluated in one call (``vectorized=True``): one surrogate integration
over all candidates, or one SUMO run with one candidate per edge. Each pair's seed is derived
from the run seed and the pair id, so a pair's result does not depend on which worker, executor
or batch computed it (local pool and Dask give identical numbers).
"""

from __future__ import annotations

import logging
import threading
import time
import warnings
import zlib
from dataclasses import asdict, dataclass, field

import numpy as np

from citysim_twin.calibration.models import ModelSpec
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.pairs import Pair
from citysim_twin.calibration.simulate import (
    replay_speeds,
    resolve_backend,
    simulate_pair,
    simulate_sumo_batch,
)
from citysim_twin.calibration.surrogate import simulate_idm

log = logging.getLogger(__name__)

DEFAULT_OBJECTIVE = Objective()
"""The objective of a fit when none is given (frozen: safe to share)."""


@dataclass(frozen=True)
class DESettings:
    """Differential-evolution settings (scipy names)."""

    popsize: int = 10
    maxiter: int = 60
    tol: float = 0.005
    mutation: tuple[float, float] = (0.5, 1.0)
    recombination: float = 0.7


@dataclass
class PairFit:
    """Result of fitting one pair (JSON-friendly; one checkpoint line)."""

    pair_id: str
    follower_class: str
    params: dict[str, float]
    cost: float
    nrmse_spacing: float
    nrmse_speed: float
    collision: bool
    nfev: int
    seconds: float
    backend: str
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict) -> PairFit:
        return cls(**d)


def pair_seed(seed: int, pair_id: str) -> int:
    """Deterministic per-pair seed from the run seed and the pair id."""
    return (int(seed) * 1_000_003 + zlib.crc32(pair_id.encode())) % (2**32)


def evaluate(pair: Pair, model: ModelSpec, X: np.ndarray, objective: Objective,
             backend: str = "auto") -> dict[str, np.ndarray]:
    """Objective parts and ``cost`` for parameter rows ``X`` (M, D) on one pair."""
    return evaluate_batch([(pair, np.atleast_2d(X))], model, objective, backend)[0]


def evaluate_batch(
    items: list[tuple[Pair, np.ndarray]], model: ModelSpec, objective: Objective,
    backend: str = "auto",
) -> list[dict[str, np.ndarray]]:
    """Evaluate many (pair, parameter rows) items in one vectorised simulation.

    Each item's objective is computed on a contiguous (T, M) block, so its numbers do not depend
    on what else was in the batch.
    """
    backend = resolve_backend(model, backend)
    if backend == "surrogate":
        sims = _simulate_surrogate_batch(items, model)
    else:
        sims = simulate_sumo_batch(items, model)
    out = []
    for (pair, _X), (x, v) in zip(items, sims):
        gap_sim = pair.leader_rear[:, None] - x
        parts = objective.parts(gap_sim, v, pair.gap, pair.follower_speed)
        parts["cost"] = objective.combine(parts)
        out.append(parts)
    return out


def _simulate_surrogate_batch(items, model: ModelSpec):
    """Concatenate all candidates as columns (leaders padded to the longest pair)."""
    if len(items) == 1:
        pair, X = items[0]
        return [simulate_pair(pair, model, X, "surrogate")]
    t_max = max(p.n_steps for p, _ in items)
    counts = [len(X) for _, X in items]
    rear = np.empty((t_max, len(items)))
    speed = np.zeros((t_max, len(items)))
    for j, (p, _X) in enumerate(items):
        rear[: p.n_steps, j] = p.leader_rear
        rear[p.n_steps :, j] = p.leader_rear[-1]
        speed[: p.n_steps, j] = replay_speeds(p)
    col_pair = np.repeat(np.arange(len(items)), counts)
    X = np.concatenate([X for _, X in items])
    x0 = np.concatenate([np.full(c, p.follower_front[0]) for (p, _), c in zip(items, counts)])
    v0 = np.concatenate([np.full(c, p.initial_speed) for (p, _), c in zip(items, counts)])
    params = {name: X[:, j] for j, name in enumerate(model.names)} | dict(model.fixed)
    x, v = simulate_idm(rear[:, col_pair], speed[:, col_pair], x0, v0, params, items[0][0].dt)
    out, c0 = [], 0
    for (p, _X), c in zip(items, counts):
        sl = slice(c0, c0 + c)
        out.append((np.ascontiguousarray(x[: p.n_steps, sl]),
                    np.ascontiguousarray(v[: p.n_steps, sl])))
        c0 += c
    return out


class _Lockstep:
    """Batches the population evaluations of DE solvers running in threads (one per pair).

    Each solver thread hands its population to :meth:`cost`; when every still-running solver
    has done so, the last one evaluates them all in one vectorised call and wakes the others.
    """

    def __init__(self, pairs: list[Pair], model: ModelSpec, objective: Objective, backend: str) -> None:
        self.pairs, self.model, self.objective, self.backend = pairs, model, objective, backend
        self.cond = threading.Condition()
        self.active = len(pairs)
        self.waiting: dict[int, np.ndarray] = {}
        self.results: dict[int, np.ndarray | Exception] = {}

    def _run_waiting(self) -> None:
        slots = sorted(self.waiting)
        try:
            parts = evaluate_batch(
                [(self.pairs[s], self.waiting[s]) for s in slots], self.model, self.objective,
                self.backend,
            )
            for s, pt in zip(slots, parts):
                self.results[s] = pt["cost"]
        except Exception as exc:  # hand the error to every waiting solver
            for s in slots:
                self.results[s] = exc
        self.waiting.clear()
        self.cond.notify_all()

    def cost(self, slot: int, X: np.ndarray) -> np.ndarray:
        with self.cond:
            self.waiting[slot] = X
            if len(self.waiting) == self.active:
                self._run_waiting()
            else:
                self.cond.wait_for(lambda: slot in self.results)
            result = self.results.pop(slot)
        if isinstance(result, Exception):
            raise result
        return result

    def finished(self) -> None:
        with self.cond:
            self.active -= 1
            if self.waiting and len(self.waiting) == self.active:
                self._run_waiting()


def fit_pairs(
    pairs: list[Pair],
    model: ModelSpec,
    objective: Objective = DEFAULT_OBJECTIVE,
    *,
    seed: int = 0,
    settings: DESettings = DESettings(),
    backend: str = "auto",
) -> list[PairFit]:
    """Fit ``model`` to every pair (one DE per pair, populations evaluated together)."""
    backend = resolve_backend(model, backend)
    if not pairs:
        return []
    lock = _Lockstep(pairs, model, objective, backend)
    results: list[PairFit | BaseException | None] = [None] * len(pairs)

    def solve(slot: int) -> None:
        try:
            results[slot] = _solve_one(pairs[slot], model, objective, seed, settings, backend,
                                       lambda X: lock.cost(slot, X))
        except BaseException as exc:  # reported below, in the caller's thread
            results[slot] = exc
        finally:
            lock.finished()

    threads = [threading.Thread(target=solve, args=(i,), daemon=True) for i in range(len(pairs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    fits: list[PairFit] = []
    for r in results:
        if isinstance(r, BaseException):
            raise r
        if r is None:  # every thread stores a fit or an error before it ends
            raise RuntimeError("fit_pairs: a solver thread ended without a result")
        fits.append(r)
    best = [(p, np.array([list(r.params.values())])) for p, r in zip(pairs, fits)]
    finals = evaluate_batch(best, model, objective, backend)
    for r, parts in zip(fits, finals):
        r.cost = float(parts["cost"][0])
        r.nrmse_spacing = float(parts["nrmse_spacing"][0])
        r.nrmse_speed = float(parts["nrmse_speed"][0])
        r.collision = bool(parts["collision_fraction"][0] > 0)
    return fits


def _solve_one(pair, model, objective, seed, settings, backend, batch_cost) -> PairFit:
    t0 = time.perf_counter()
    nfev = 0

    def cost(Xt: np.ndarray) -> np.ndarray:  # scipy passes (D, S)
        nonlocal nfev
        X = np.atleast_2d(Xt.T) if Xt.ndim == 2 else Xt[None, :]
        nfev += len(X)
        return batch_cost(np.ascontiguousarray(X))

    from scipy.optimize import differential_evolution  # noqa: PLC0415 (scipy.optimize: ~0.5 s of CLI start-up)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        res = differential_evolution(
            cost, model.bounds, seed=pair_seed(seed, pair.pair_id), popsize=settings.popsize,
            maxiter=settings.maxiter, tol=settings.tol, mutation=settings.mutation,
            recombination=settings.recombination, init="latinhypercube", polish=False,
            updating="deferred", vectorized=True,
        )
    return PairFit(
        pair_id=pair.pair_id, follower_class=pair.follower_class,
        params={n: float(v) for n, v in zip(model.names, np.asarray(res.x, float))},
        cost=float(res.fun), nrmse_spacing=float("nan"), nrmse_speed=float("nan"),
        collision=False, nfev=int(nfev), seconds=time.perf_counter() - t0, backend=backend,
    )


def fit_pair(
    pair: Pair,
    model: ModelSpec,
    objective: Objective = DEFAULT_OBJECTIVE,
    *,
    seed: int = 0,
    settings: DESettings = DESettings(),
    backend: str = "auto",
) -> PairFit:
    """Fit ``model`` to one pair (same numbers as the pair gets inside :func:`fit_pairs`)."""
    return fit_pairs([pair], model, objective, seed=seed, settings=settings, backend=backend)[0]
