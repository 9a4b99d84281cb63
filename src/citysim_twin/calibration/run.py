"""``calibrate``: recording → pairs → per-pair fits (pool or Dask) → class fits → outputs.

:func:`calibrate` is what the pipeline's calibrate job, tests and benchmarks call (with the
tracks already read). The per-pair fits are the only
heavy step: they run as fixed chunks on the chosen executor, each finished chunk is appended to
the checkpoint, and a rerun with the same inputs and settings resumes from it. Everything after
that is cheap and runs in this process: the train/validation split, per-class and global
estimates with bootstrap uncertainty, validation errors, ground-truth comparison (synthetic
recordings), the vTypes file, plots and the report.
"""

from __future__ import annotations

import hashlib
import json
import logging
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from citysim_twin.calibration import aggregate
from citysim_twin.calibration.executors import (
    ChunkTask,
    check_executor_options,
    open_executor,
    run_chunk,
)
from citysim_twin.calibration.fit import DESettings, PairFit, evaluate_batch
from citysim_twin.calibration.joint import fit_jointly, mean_cost
from citysim_twin.calibration.models import ModelSpec, get_model
from citysim_twin.calibration.objective import Objective
from citysim_twin.calibration.outputs import (
    CLASSES,
    Checkpoint,
    pairs_table_csv,
    vtypes_xml,
    write_plots,
    write_text,
)
from citysim_twin.calibration.pairs import Pair, PairOptions, PairReport, extract_pairs
from citysim_twin.calibration.simulate import resolve_backend, simulate_pair
from citysim_twin.calibration.truth import COMPARED, Truth
from citysim_twin.console import progress_task
from citysim_twin.errors import UserInputError
from citysim_twin.fileio import write_json
from citysim_twin.scenario import Scenario

log = logging.getLogger(__name__)

SMOOTHING_NOTE = (
    "Observed box centres are smoothed (Savitzky-Golay, quadratic, window smooth_s) before the "
    "gap and the follower's arc length are computed; speeds are derivatives of the smoothed "
    "positions; the pair is resampled to the SUMO step (every step_frames-th frame)."
)


@dataclass(frozen=True)
class CalibrationConfig:
    """Everything that decides a calibration's numbers (executor choice does not)."""

    model: str = "idm"
    pairs: PairOptions = PairOptions()
    objective: Objective = Objective()
    settings: DESettings = DESettings()
    backend: str = "auto"
    seed: int = 0
    max_pairs: int | None = None
    val_fraction: float = 0.3
    chunk_size: int = 32
    n_boot: int = 200
    max_pair_cost: float = 1.0
    n_plots: int = 4
    confirm_pairs: int = 5
    joint_fits: bool = True
    min_class_pairs: int = 5

    def key(self, pairs: list[Pair]) -> str:
        """Hash of the settings and the pair data: the checkpoint's identity."""
        h = hashlib.sha256(json.dumps(asdict(self), sort_keys=True, default=str).encode())
        for p in pairs:
            h.update(p.pair_id.encode())
            for a in (p.leader_front, p.follower_front, p.follower_speed, p.leader_speed):
                h.update(np.ascontiguousarray(a).tobytes())
        return h.hexdigest()[:20]


@dataclass
class FitRun:
    """The per-pair fits of a run and how they were obtained."""

    fits: list[PairFit]
    from_checkpoint: int
    executor: str
    seconds: float
    evaluations: int = field(default=0)


def select_pairs(pairs: list[Pair], max_pairs: int | None, seed: int) -> list[Pair]:
    """All pairs sorted by id, or a seeded, order-independent subset of ``max_pairs``."""
    pairs = sorted(pairs, key=lambda p: p.pair_id)
    if max_pairs is None or max_pairs >= len(pairs):
        return pairs
    if max_pairs < 1:
        raise UserInputError(f"--max-pairs must be >= 1, got {max_pairs}")
    rank = sorted(pairs, key=lambda p: hashlib.sha256(f"{seed}:{p.pair_id}".encode()).digest())
    return sorted(rank[:max_pairs], key=lambda p: p.pair_id)


def fit_all(
    pairs: list[Pair], config: CalibrationConfig, checkpoint: Checkpoint | None, *,
    scheduler: str | None = None, workers: int = 2,
    on_chunk: Callable[[int], None] | None = None,
) -> FitRun:
    """Per-pair fits of ``pairs`` (resuming from ``checkpoint``), in ``pairs`` order."""
    model = get_model(config.model)
    backend = resolve_backend(model, config.backend)
    t0 = time.perf_counter()
    done = checkpoint.load() if checkpoint else {}
    todo = [p for p in pairs if p.pair_id not in done]
    from_checkpoint = len(pairs) - len(todo)
    if from_checkpoint:
        log.info("resuming: %d of %d pairs already fitted (checkpoint)", from_checkpoint,
                 len(pairs))
    todo.sort(key=lambda p: (-p.n_steps, p.pair_id))  # similar lengths share a chunk
    chunks = [todo[i : i + config.chunk_size] for i in range(0, len(todo), config.chunk_size)]
    description = "nothing to run (all pairs from the checkpoint)"
    evaluations = 0
    if chunks:
        with open_executor(scheduler, workers, needs_sumo=backend == "sumo") as (ex, description):
            log.info("fitting %d pairs in %d chunks on %s", len(todo), len(chunks), description)
            with progress_task(f"calibrate {config.model}", len(pairs)) as advance:
                advance(from_checkpoint)
                pending = {
                    ex.submit(run_chunk, ChunkTask(tuple(c), config.model, config.objective,
                                                   config.settings, config.seed, backend)): c
                    for c in chunks
                }
                try:
                    while pending:
                        finished, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                        for fut in finished:
                            chunk = pending.pop(fut)
                            results = fut.result()
                            if checkpoint:
                                checkpoint.append(results)
                            for r in results:
                                fit = PairFit.from_json(r)
                                done[fit.pair_id] = fit
                                evaluations += fit.nfev
                            advance(len(chunk))
                            if on_chunk:
                                on_chunk(len(chunk))
                except BaseException:
                    for fut in pending:  # finished chunks are in the checkpoint; drop the rest
                        fut.cancel()
                    raise
    return FitRun([done[p.pair_id] for p in pairs], from_checkpoint, description,
                  time.perf_counter() - t0, evaluations)


def _mean(values) -> float | None:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else None


def _evaluate_with(pairs, params_of, model: ModelSpec, objective, backend) -> list[dict]:
    """Objective parts of each pair simulated with ``params_of(pair)`` (one row each)."""
    if not pairs:
        return []
    items = [(p, np.array([[params_of(p)[n] for n in model.names]])) for p in pairs]
    parts = evaluate_batch(items, model, objective, backend)
    return [{k: float(v[0]) for k, v in pt.items()} for pt in parts]


def _summary(parts: list[dict]) -> dict:
    return {
        "pairs": len(parts),
        "objective": _mean(p["cost"] for p in parts),
        "nrmse_spacing": _mean(p["nrmse_spacing"] for p in parts),
        "nrmse_speed": _mean(p["nrmse_speed"] for p in parts),
        "collisions": int(sum(p["collision_fraction"] > 0 for p in parts)),
    }


def calibrate(
    scenario: Scenario,
    config: CalibrationConfig = CalibrationConfig(),
    *,
    tracks: pd.DataFrame,
    truth: Truth | None = None,
    out_dir: str | Path = "out",
    scheduler: str | None = None,
    workers: int = 2,
    recording: str | Path | None = None,
    report_extra: dict | None = None,
    on_chunk: Callable[[int], None] | None = None,
    staging: str | Path | None = None,
) -> dict:
    """Calibrate ``config.model`` on a site's canonical ``tracks``; write outputs; return the
    report.

    ``truth``: the recording's ground truth (synthetic recordings), compared with the fit;
    ``recording``: where the tracks came from (default ``tracks.attrs['source']``);
    ``report_extra``: further report keys (e.g. the georeference). Which recording to read is
    the caller's choice (:func:`citysim_twin.pipeline.calibrate`). ``staging``: write the outputs
    there instead of ``<out_dir>/<site>/`` (the caller swaps them in); the checkpoint always
    lives in ``<out_dir>/<site>/.checkpoint``, so an interrupted run keeps its fits.
    """
    t0 = time.perf_counter()
    model = get_model(config.model)
    backend = resolve_backend(model, config.backend)
    check_executor_options(scheduler, workers)
    config.pairs.validate()
    if not 0.0 <= config.val_fraction < 1.0:
        raise UserInputError(f"validation fraction must be in [0, 1), got {config.val_fraction}")
    pairs, pair_report = extract_pairs(
        tracks, config.pairs, vehicle_class=truth.vehicle_class if truth else None
    )
    pairs = select_pairs(pairs, config.max_pairs, config.seed)
    if not pairs:
        raise UserInputError(no_pairs_message(pair_report, config.pairs, report_extra or {}))
    site_dir = Path(out_dir) / scenario.name
    checkpoint = Checkpoint(site_dir / ".checkpoint", config.key(pairs))
    run = fit_all(pairs, config, checkpoint, scheduler=scheduler, workers=workers,
                  on_chunk=on_chunk)
    write_dir = site_dir if staging is None else Path(staging)
    report = summarise(scenario, config, model, backend, pairs, pair_report, run, truth, write_dir,
                       checkpoint_dir=checkpoint.path.parent)
    report["recording"] = str(recording) if recording else tracks.attrs.get("source")
    report["synthetic"] = bool(tracks.attrs.get("synthetic", False))
    report.update(report_extra or {})
    report["seconds"] = time.perf_counter() - t0
    write_json(write_dir / "calibration_report.json", report)
    checkpoint.remove()
    return report


DROP_REASONS = {
    "gap_not_positive": "the boxes overlap (gap <= 0)",
    "gap_above_max": "the leader is farther ahead than max_gap_m",
    "lateral_offset_above_max": "the leader is beside the follower rather than ahead",
    "follower_stationary": "the follower never moves",
}


def no_pairs_message(report: PairReport, options: PairOptions, extra: dict) -> str:
    """Why no leader–follower pair was found, the real cause first: no lane information, no
    following episode, all too short (then --min-duration helps), or the checks they failed."""
    where = "in the recording"
    if report.rows and report.rows_without_lane >= report.rows:
        why = "; ".join(extra.get("lanes", {}).get("why", [])) or (
            "the rows have no laneId and the site no lane polygons")
        return (f"no leader-follower pairs {where}: no lane information ({why}); give the "
                "site's lanes (a CitySim lane .npy in the scenario's [lanes] file) or a built "
                "network to map-match on (citysim-twin build SITE --osm FILE, then the same "
                "--out, or --network NET)")
    on_lane = report.rows - report.rows_without_lane
    source = extra.get("lanes_source", "the recording's laneIds")
    if report.candidates == 0:
        return (f"no leader-follower pairs {where}: no following episodes ({on_lane} of "
                f"{report.rows} rows of {report.vehicles} vehicles have a lane, from {source}, "
                "but no vehicle ever had another directly ahead in the same lane)")
    short = report.dropped.get("shorter_than_min_duration", 0)
    if short == report.candidates:
        return (f"no leader-follower pairs {where}: all {report.candidates} following episodes "
                f"are shorter than --min-duration {options.min_duration_s:g} s (the longest "
                f"lasts {report.longest_candidate_s:.1f} s; lanes from {source}); a smaller "
                "--min-duration would keep some")
    reasons = ", ".join(f"{n} {DROP_REASONS.get(k, k.replace('_', ' '))}"
                        for k, n in sorted(report.dropped.items()))
    return (f"no leader-follower pairs {where}: all {report.candidates} following episodes "
            f"(lanes from {source}) failed the pair checks: {reasons}")


AT_BOUND_FRACTION = 0.02
"""An estimate within this fraction of its search range [-] of a bound is flagged."""


def at_bound(estimates: dict, model: ModelSpec) -> list[dict]:
    """Every class estimate within :data:`AT_BOUND_FRACTION` of its search range of a bound
    (the optimiser was stopped by the bound: the value is not an estimate of the parameter)."""
    out = []
    for cls in sorted(estimates):
        for p in model.params:
            if p.name not in estimates[cls]:
                continue
            value = float(estimates[cls][p.name].value)
            tol = AT_BOUND_FRACTION * (p.upper - p.lower)
            for side, bound in (("lower", p.lower), ("upper", p.upper)):
                if abs(value - bound) <= tol:
                    out.append({"class": cls, "param": p.name, "value": value, "bound": side,
                                "bound_value": bound, "unit": p.unit})
    return out


def summarise(scenario, config, model, backend, pairs, pair_report: PairReport, run: FitRun,
              truth: Truth | None, site_dir: Path, *, checkpoint_dir: Path | None = None) -> dict:
    """Split, class estimates, validation, truth comparison; writes vTypes, table, plots (into
    ``site_dir``; ``checkpoint_dir``, default ``site_dir/.checkpoint``, named when no fit is
    usable)."""
    objective = config.objective
    fits = {f.pair_id: f for f in run.fits}
    is_val = {p.pair_id: aggregate.is_validation(config.seed, p.follower_id, config.val_fraction)
              for p in pairs}
    train = [p for p in pairs if not is_val[p.pair_id]]
    val = [p for p in pairs if is_val[p.pair_id]]
    if not train:
        train, val = val, []
    estimates = aggregate.class_estimates(
        [fits[p.pair_id] for p in train], model.names, n_boot=config.n_boot, seed=config.seed,
        max_cost=config.max_pair_cost, min_pairs=config.min_class_pairs,
    )
    if aggregate.GLOBAL not in estimates:
        raise UserInputError(
            f"none of the {len(train)} training pair(s) has a usable fit (objective <= "
            f"{config.max_pair_cost:g}, no collision); see "
            f"{checkpoint_dir or site_dir / '.checkpoint'} for the fits"
        )

    def class_params(p: Pair) -> dict[str, float]:
        return aggregate.params_for(estimates, p.follower_class)

    with_class = _evaluate_with(pairs, class_params, model, objective, backend)
    by_id = dict(zip((p.pair_id for p in pairs), with_class))
    train_parts = [by_id[p.pair_id] for p in train]
    val_parts = [by_id[p.pair_id] for p in val]
    confirm = _confirm_in_sumo(pairs[: config.confirm_pairs], fits, model, objective, backend)

    lengths = {}
    for cls in {p.follower_class for p in pairs}:
        own = [p.follower_length for p in pairs if p.follower_class == cls]
        lengths[cls] = float(np.median(own))
    observed_classes = {p.follower_class for p in pairs}
    vtype_classes = sorted(set(CLASSES) | observed_classes)
    sources = {c: aggregate.estimate_source(estimates, c) for c in vtype_classes}
    vtype_params = {c: aggregate.params_for(estimates, c) for c in vtype_classes}
    vt_name = f"{scenario.name}.vtypes.add.xml"
    write_text(site_dir / vt_name, vtypes_xml(model, vtype_params, lengths, sources,
                                              scenario.name))
    rows = []
    for p in pairs:
        f = fits[p.pair_id]
        rows.append({"pair_id": p.pair_id, "class": p.follower_class,
                     "set": "validation" if is_val[p.pair_id] else "train",
                     "duration_s": p.duration_s, "cost_pair_fit": f.cost,
                     "cost_class_params": by_id[p.pair_id]["cost"], "nfev": f.nfev}
                    | {n: f.params[n] for n in model.names})
    write_text(site_dir / "calibration_pairs.csv", pairs_table_csv(rows))
    plots = _plots(site_dir / "calibration_plots", (val or train)[: config.n_plots], fits,
                   class_params, model, backend)

    report = {
        "site": scenario.name,
        "model": model.name,
        "model_spec": model.describe(),
        "backend": backend,
        "pairs_used": estimates[aggregate.GLOBAL][model.names[0]].n_pairs,
        "pairs_train": len(train),
        "pairs_validation": len(val),
        "pairs_fitted": len(pairs),
        "pairs_from_checkpoint": run.from_checkpoint,
        "pair_extraction": pair_report.describe() | {"options": asdict(config.pairs),
                                                      "smoothing": SMOOTHING_NOTE},
        "params": {c: {n: e.describe() for n, e in est.items()} for c, est in estimates.items()},
        "params_note": "value = median of per-pair fits over the class's training pairs; "
                       "std_error/ci95 from a seeded bootstrap over those pairs; pair_iqr = "
                       f"between-pair spread. A class with fewer than {config.min_class_pairs} "
                       "usable training pairs takes its group's pooled estimate (light = "
                       "car+suv, heavy = truck+bus), else global: see class_sources.",
        "class_sources": sources,
        "at_bound": at_bound(estimates, model),
        "at_bound_rule": f"estimate within {AT_BOUND_FRACTION:.0%} of the search range of a "
                         "bound (model_spec params bounds)",
        "nrmse_train": _summary(train_parts)["objective"],
        "nrmse_val": _summary(val_parts)["objective"] if val_parts else None,
        "validation": {
            "train_class_params": _summary(train_parts),
            "validation_class_params": _summary(val_parts) if val_parts else None,
            "train_per_pair_fit": _summary([_fit_parts(fits[p.pair_id]) for p in train]),
            "validation_per_pair_fit": (_summary([_fit_parts(fits[p.pair_id]) for p in val])
                                        if val else None),
            "note": "nrmse_train / nrmse_val = mean over pairs of the objective "
                    "(NRMSE spacing + NRMSE speed by default) with the class parameters",
        },
        "objective": objective.describe(),
        "optimiser": {"method": "scipy.optimize.differential_evolution", "seed": config.seed,
                      "per_pair_seed": "crc32(pair_id) mixed with the seed"}
                     | asdict(config.settings),
        "executor": run.executor,
        "evaluations": int(sum(f.nfev for f in run.fits)),
        "fit_seconds": run.seconds,
        "evaluations_per_s": (run.evaluations / run.seconds) if run.evaluations else None,
        "sumo_confirmation": confirm,
        "files": {"vtypes": vt_name, "pairs_table": "calibration_pairs.csv",
                  "plots": [f"calibration_plots/{n}" for n in plots]},
    }
    if config.joint_fits and backend == "surrogate":
        report["joint_fits"] = _joint_fits(estimates, train, val, model, objective, config.seed)
    if truth is not None and model.name != "idm":
        report["ground_truth"] = {"note": "the synthetic ground truth is IDM; parameters of "
                                          f"{model.name} are not comparable with it"}
    elif truth is not None:
        report["ground_truth"] = _truth_check(truth, estimates, train, val, model, objective,
                                              backend, report["nrmse_val"])
    return report


def _joint_fits(estimates, train, val, model, objective, seed) -> dict:
    """Per class (and global) one parameter set fitted to all its training pairs at once."""
    out = {}
    for k, cls in enumerate(sorted(estimates)):
        mine = [p for p in train if aggregate.belongs(p.follower_class, cls)]
        held = [p for p in val if aggregate.belongs(p.follower_class, cls)]
        start = {n: e.value for n, e in estimates[cls].items()}
        params, cost, used = fit_jointly(mine, model, objective, seed=seed + k, start=start)
        x = np.array([[params[n] for n in model.names]])
        out[cls] = {
            "params": params, "objective_train": cost, "train_pairs": used,
            "objective_val": float(mean_cost(held, model, objective, x)[0]) if held else None,
            "objective_val_with_medians": (
                float(mean_cost(held, model, objective,
                                np.array([[start[n] for n in model.names]]))[0])
                if held else None),
        }
    return out


def _fit_parts(f: PairFit) -> dict:
    return {"cost": f.cost, "nrmse_spacing": f.nrmse_spacing, "nrmse_speed": f.nrmse_speed,
            "collision_fraction": 1.0 if f.collision else 0.0}


def _confirm_in_sumo(pairs, fits, model, objective, backend) -> dict | None:
    """Re-run a few per-pair optima in SUMO (the surrogate is exact: differences ≈ 0)."""
    if backend == "sumo" or not pairs:
        return None
    parts_sur = _evaluate_with(pairs, lambda p: fits[p.pair_id].params, model, objective, backend)
    parts_sumo = _evaluate_with(pairs, lambda p: fits[p.pair_id].params, model, objective, "sumo")
    diff = [abs(a["cost"] - b["cost"]) for a, b in zip(parts_sur, parts_sumo)]
    return {"pairs": len(pairs), "max_abs_objective_difference": float(max(diff))}


def _plots(folder, pairs, fits, class_params, model, backend) -> list[str]:
    panels = []
    for p in pairs:
        X = np.array([[fits[p.pair_id].params[n] for n in model.names],
                      [class_params(p)[n] for n in model.names]])
        x, _v = simulate_pair(p, model, X, backend)
        t = np.arange(p.n_steps) * p.dt
        panels.append({"pair": p.pair_id, "class": p.follower_class, "t": t, "observed": p.gap,
                       "curves": {"per-pair fit": p.leader_rear - x[:, 0],
                                  f"{p.follower_class} parameters": p.leader_rear - x[:, 1]}})
    return write_plots(folder, panels) if panels else []


def _truth_check(truth: Truth, estimates, train, val, model, objective, backend, nrmse_val):
    """Fitted class parameters vs the generating ones, and validation NRMSE with the truth."""
    out: dict = {"tolerance": 0.10, "compared": list(COMPARED), "classes": {}}
    ok_all, compared = True, 0
    for cls in sorted({p.follower_class for p in train} & set(truth.class_means)):
        source = aggregate.estimate_source(estimates, cls)
        est = estimates[source]
        followers = sorted({p.follower_id for p in train if p.follower_class == cls})
        rows = {}
        for n in COMPARED:
            if n not in est:
                continue
            dist = truth.class_means.get(cls, {}).get(n)
            used = [truth.idm[f][n] for f in followers if f in truth.idm and n in truth.idm[f]]
            used_mean = float(np.mean(used)) if used else None
            fitted = est[n].value
            rows[n] = {
                "fitted": fitted,
                "distribution_mean": dist,
                "followers_mean": used_mean,
                "rel_error_vs_distribution": (fitted / dist - 1.0) if dist else None,
                "rel_error_vs_followers": (fitted / used_mean - 1.0) if used_mean else None,
            }
            if n in ("tau", "minGap", "accel") and used_mean:
                ok_all &= abs(fitted / used_mean - 1.0) <= 0.10
                compared += 1
        out["classes"][cls] = {"train_pairs": len([p for p in train if p.follower_class == cls]),
                               "estimate_source": source, "params": rows}
    out["tau_minGap_accel_within_10pct_of_followers_mean"] = bool(ok_all) if compared else None
    if val:
        def true_class_params(p: Pair) -> dict[str, float]:
            fitted = aggregate.params_for(estimates, p.follower_class)
            means = truth.class_means.get(p.follower_class, {})
            return fitted | {n: means[n] for n in COMPARED if n in means and n in fitted}

        def true_vehicle_params(p: Pair) -> dict[str, float]:
            fitted = aggregate.params_for(estimates, p.follower_class)
            own = truth.idm.get(p.follower_id, {})
            return fitted | {n: own[n] for n in COMPARED if n in own and n in fitted}

        true_cls = _summary(_evaluate_with(val, true_class_params, model, objective, backend))
        true_veh = _summary(_evaluate_with(val, true_vehicle_params, model, objective, backend))
        out["nrmse_val_true_class_params"] = true_cls["objective"]
        out["nrmse_val_true_vehicle_params"] = true_veh["objective"]
        out["nrmse_val_ratio_to_true_class_params"] = (
            nrmse_val / true_cls["objective"] if nrmse_val and true_cls["objective"] else None
        )
        out["nrmse_note"] = (
            "true-parameter runs use the generating tau/minGap/accel/decel (class means, or each "
            "follower's own) with the fitted class desired speed (the synthesizer's desired speed "
            "is speedFactor x the lane limit, not one number)"
        )
    return out
