"""PET from footprints: the perpendicular-crossing formula of safety_notes.md, rate independence,
symmetry, standing vehicles, and box ≤ centre."""

from __future__ import annotations

import numpy as np
import pytest

from citysim_twin.safety.pet import PetParams, build_pieces, pair_pet
from citysim_twin.safety.scenes import scene, straight_track

L, W = 4.5, 1.8


def crossing(fps: float, va=10.0, vb=8.0, centre_pet=0.8, swap=False):
    """A eastbound through the origin at t = 5 s; B northbound through it centre_pet later."""
    ta, tb = 5.0, 5.0 + centre_pet
    a = straight_track(1, -va * ta, 0.0, 0.0, va, t1=12.0, fps=fps)
    b = straight_track(2, 0.0, -vb * tb, np.pi / 2, vb, t1=12.0, fps=fps)
    if swap:
        a["car_id"], b["car_id"] = 2, 1
    return scene([a, b], fps)


def formula(va=10.0, vb=8.0, centre_pet=0.8):
    return centre_pet - (L / 2 + W / 2) / va - (L / 2 + W / 2) / vb


@pytest.mark.parametrize("fps", [30.0, 25.0, 10.0])
def test_perpendicular_crossing_matches_the_formula_at_any_rate(fps):
    r = pair_pet(crossing(fps))
    assert len(r) == 1
    assert r["pet_box"][0] == pytest.approx(formula(), abs=1e-6)  # 0.09125 s, not 0.133 s
    assert r["pet_centre"][0] == pytest.approx(0.8, abs=1e-9)
    assert not r["pet_overlap"][0]
    # the conflict point lies at the corner region the two footprints share
    assert r["x_pet"][0] > 0 and r["y_pet"][0] < 0


@pytest.mark.parametrize("va,vb,cp", [(12.0, 6.0, 1.5), (7.0, 13.0, 2.2), (10.0, 10.0, 3.0)])
def test_formula_over_speeds_and_order(va, vb, cp):
    r = pair_pet(crossing(30.0, va, vb, cp))
    assert r["pet_box"][0] == pytest.approx(formula(va, vb, cp), abs=1e-6)
    swapped = pair_pet(crossing(30.0, va, vb, cp, swap=True))
    assert swapped["pet_box"][0] == pytest.approx(r["pet_box"][0], abs=1e-9)


def test_simultaneous_occupation_is_an_overlap_not_a_pet():
    r = pair_pet(crossing(30.0, centre_pet=0.1))
    assert r["pet_overlap"][0] and r["pet_box"][0] == 0.0


def test_parallel_lanes_have_no_pet():
    a = straight_track(1, 0.0, 0.0, 0.0, 10.0)
    b = straight_track(2, -5.0, 3.6, 0.0, 12.0)
    assert pair_pet(scene([a, b])).empty


def test_standing_vehicle_is_one_piece_and_clearance_means_no_pet():
    # B stands 20 s with its footprint 0.5 m clear of A's path: no shared point, no PET
    b = straight_track(2, 0.0, 10.0, -np.pi / 2, 0.0, t1=20.0)
    a = straight_track(1, -80.0, 10.0 - (L / 2 + W / 2) - 0.5, 0.0, 10.0, t1=12.0)
    p = build_pieces(scene([b, a]))
    assert (p.track == 2).sum() == 1  # 600 frames of standing still: one piece
    assert pair_pet(scene([b, a])).empty


def test_stop_then_go_crossing_matches_the_formula():
    """B waits at the origin (heading north) until t = 20 s, then leaves at 10 m/s; A passes
    eastbound with its centre at the origin at t_c. PET = (t_c − 20) − 2·(L/2 + W/2)/10."""
    import pandas as pd

    stand = straight_track(2, 0.0, 0.0, np.pi / 2, 0.0, t1=20.0)
    go = straight_track(2, 0.0, 0.0, np.pi / 2, 10.0, t0=20.0 + 1 / 30, t1=30.0)
    go["y"] = 10.0 * (go["t"] - 20.0)
    t_c = 22.63
    a = straight_track(1, -10.0 * t_c, 0.0, 0.0, 10.0, t1=30.0)
    r = pair_pet(scene([pd.concat([stand, go]), a]))
    assert r["pet_box"][0] == pytest.approx((t_c - 20.0) - 2 * (L / 2 + W / 2) / 10.0, abs=1e-6)
    assert r["pet_centre"][0] == pytest.approx(t_c - 20.0, abs=1e-6)
    # track 2 (B) leaves the shared point at 20 + 3.15/10 s, track 1 (A) arrives 2 s later
    assert r["t_pet_b"][0] == pytest.approx(20.315, abs=1e-6)
    assert r["t_pet_a"][0] == pytest.approx(22.315, abs=1e-6)


def test_box_pet_never_exceeds_centre_pet():
    rng = np.random.default_rng(5)
    parts = []
    for k in range(12):
        h = rng.choice([0.0, np.pi / 2, np.pi, -np.pi / 2])
        v = rng.uniform(6, 14)
        t_mid = rng.uniform(3, 12)
        off = rng.choice([-1.75, 1.75])
        x0 = -np.cos(h) * v * t_mid + np.sin(h) * off
        y0 = -np.sin(h) * v * t_mid - np.cos(h) * off
        parts.append(straight_track(k + 1, x0, y0, h, v, t1=25.0))
    r = pair_pet(scene(parts), PetParams())
    both = r[np.isfinite(r["pet_centre"]) & ~r["pet_overlap"]]
    assert len(both) >= 5
    assert (both["pet_box"] <= both["pet_centre"] + 1e-9).all()


def test_result_is_independent_of_the_grid_and_of_the_refinement_shortcuts():
    from citysim_twin.safety.scenes import crossing_traffic

    tracks = crossing_traffic(1.5, seed=8, vehicles_per_min=70)
    fast = pair_pet(tracks)
    exhaustive = pair_pet(tracks.sample(frac=1.0, random_state=2),
                          PetParams(cell_m=2.5, refine_cells=10**6, refine_slack_s=1e9))
    assert len(fast) > 50
    merged = fast.merge(exhaustive, on=["track_a", "track_b"], how="outer",
                        suffixes=("", "_x"))
    assert len(merged) == len(fast) == len(exhaustive)
    assert np.allclose(merged["pet_box"], merged["pet_box_x"], atol=1e-9, rtol=0)
    assert np.allclose(merged["pet_centre"], merged["pet_centre_x"], atol=1e-9, rtol=0,
                       equal_nan=True)
