"""Class estimates: medians, bootstrap uncertainty, small-class pooling, train/validation split."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.calibration import aggregate
from citysim_twin.calibration.fit import PairFit


def _fit(i: int, cls: str, tau: float, cost: float = 0.1, collision: bool = False) -> PairFit:
    return PairFit(f"p{i}", cls, {"tau": tau}, cost, cost / 2, cost / 2, collision, 100, 0.1,
                   "surrogate")


def test_medians_bootstrap_and_pooling_of_small_classes():
    fits = [_fit(i, "car", 1.0 + 0.01 * i) for i in range(6)]
    fits += [_fit(10 + i, "truck", 1.5) for i in range(4)]
    fits += [_fit(20 + i, "bus", 1.7) for i in range(2)]
    fits += [_fit(30, "car", 9.0, cost=5.0), _fit(31, "car", 9.0, collision=True)]  # unusable
    est = aggregate.class_estimates(fits, ("tau",), n_boot=100, seed=1, min_pairs=5)
    assert est["car"]["tau"].value == pytest.approx(1.025) and est["car"]["tau"].n_pairs == 6
    lo, hi = est["car"]["tau"].ci95
    assert lo <= est["car"]["tau"].value <= hi and est["car"]["tau"].std_error > 0
    assert "truck" not in est and "bus" not in est  # 4 and 2 pairs < 5
    assert est["heavy"]["tau"].n_pairs == 6 and est["global"]["tau"].n_pairs == 12
    sources = {c: aggregate.estimate_source(est, c) for c in ("car", "suv", "truck", "bus", "van")}
    assert sources == {"car": "car", "suv": "light", "truck": "heavy", "bus": "heavy",
                       "van": "global"}
    assert aggregate.params_for(est, "bus") == {"tau": est["heavy"]["tau"].value}


def test_split_is_deterministic_by_vehicle():
    a = [aggregate.is_validation(0, v, 0.3) for v in range(2000)]
    assert a == [aggregate.is_validation(0, v, 0.3) for v in range(2000)]
    assert 0.25 < np.mean(a) < 0.35
    assert a != [aggregate.is_validation(1, v, 0.3) for v in range(2000)]
