"""Fitting: objective, per-pair DE recovery of known IDM parameters, SUMO-in-the-loop models."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.calibration.fit import DESettings, evaluate, fit_pair, fit_pairs
from citysim_twin.calibration.models import MODELS, get_model
from citysim_twin.calibration.objective import Objective, nrmse
from citysim_twin.calibration.pairs import extract_pairs
from citysim_twin.calibration.synthetic import make_platoons
from citysim_twin.errors import UserInputError

IDM = get_model("idm")


@pytest.fixture(scope="module")
def platoon_pairs():
    """SYNTHETIC SUMO platoons (IDM, known parameters) with 0.1 m box-centre noise."""
    tracks, truth = make_platoons(4, 5, 40.0, seed=11, noise_m=0.1)
    pairs, report = extract_pairs(tracks, vehicle_class={k: v["class"] for k, v in truth.items()})
    return pairs, truth, report


def test_nrmse_and_collision_penalty():
    obs = np.array([10.0, 10.0, 10.0, 10.0])
    sim = np.stack([obs, obs + 1.0, obs - 11.0], axis=1)
    np.testing.assert_allclose(nrmse(sim, obs), [0.0, 0.1, 1.1])
    obj = Objective(collision_penalty=10.0)
    cost = obj(sim, sim, obs, obs)
    assert cost[0] == 0.0 and cost[1] == pytest.approx(0.2)
    assert cost[2] == pytest.approx(2.2 + 10.0 * (1.0 + 1.0))  # every step collides
    assert Objective(speed_weight=0.0)(sim, sim * 0, obs, obs)[1] == pytest.approx(0.1)


def test_models_have_bounds_units_and_fixed_noise():
    for m in MODELS.values():
        for p in m.params:
            assert p.lower < p.default < p.upper and p.unit
        assert m.fixed["speedDev"] == 0.0
    assert MODELS["krauss"].fixed["sigma"] == 0.0
    assert all(MODELS["eidm"].fixed[k] == 0.0 for k in ("sigmaleader", "sigmagap", "sigmaerror"))
    with pytest.raises(UserInputError, match="choose one of"):
        get_model("gipps")


def test_per_pair_fits_recover_the_generating_parameters(platoon_pairs):
    pairs, truth, report = platoon_pairs
    assert report.pairs == 20 and len(pairs) == 20
    fits = fit_pairs(pairs, IDM, seed=3)
    rel = {k: [] for k in ("tau", "minGap", "accel")}
    for p, f in zip(pairs, fits):
        for k in rel:
            rel[k].append(f.params[k] / truth[p.follower_id]["params"][k] - 1.0)
        assert f.cost < 0.25 and not f.collision
    for k, errors in rel.items():
        assert abs(np.median(errors)) < 0.05, (k, np.median(errors))
    assert np.percentile(np.abs(rel["tau"]), 80) < 0.10
    # the true parameters fit about as well as the optimum (noise floor), never much better
    true_costs = [evaluate(p, IDM, np.array([[truth[p.follower_id]["params"][n]
                                              for n in IDM.names]]), Objective())["cost"][0]
                  for p in pairs]
    assert np.median([f.cost for f in fits]) <= np.median(true_costs) * 1.001


def test_lockstep_batch_gives_the_single_pair_result(platoon_pairs):
    pairs, *_ = platoon_pairs
    settings = DESettings(maxiter=15)
    together = fit_pairs(pairs[:4], IDM, seed=1, settings=settings)
    alone = [fit_pair(p, IDM, seed=1, settings=settings) for p in pairs[:4]]
    for a, b in zip(together, alone):
        assert a.params == b.params and a.cost == b.cost and a.nfev == b.nfev


@pytest.mark.parametrize("model", ["krauss", "eidm"])
def test_sumo_in_the_loop_models_are_deterministic_and_fit(platoon_pairs, model):
    pairs, *_ = platoon_pairs
    spec = get_model(model)
    X = np.array([[p.default for p in spec.params]] * 2)
    first = evaluate(pairs[0], spec, X, Objective())
    again = evaluate(pairs[0], spec, X, Objective())
    np.testing.assert_array_equal(first["cost"], again["cost"])  # noise terms are off
    assert first["cost"][0] == first["cost"][1]
    fit = fit_pair(pairs[0], spec, seed=0, settings=DESettings(popsize=4, maxiter=3))
    assert fit.backend == "sumo" and fit.cost <= first["cost"][0]


def test_surrogate_backend_refuses_models_without_one(platoon_pairs):
    pairs, *_ = platoon_pairs
    with pytest.raises(ValueError, match="no exact surrogate"):
        evaluate(pairs[0], get_model("krauss"), np.array([[1.0, 2.0, 1.0, 2.0, 15.0]]),
                 Objective(), backend="surrogate")
