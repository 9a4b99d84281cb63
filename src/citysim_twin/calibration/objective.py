"""Goodness of fit of a simulated follower against the observed one.

Default objective (calibration_notes.md): ``NRMSE(spacing) + NRMSE(speed)`` with
``NRMSE(a) = sqrt(mean((a_sim − a_obs)²)) / sqrt(mean(a_obs²))``; the weights are configurable
(``speed_weight=0`` fits spacing only). A run in which the simulated gap (leader rear − follower
front) goes negative gets ``collision_penalty · (1 + fraction of colliding steps)`` added.
All functions are vectorised over columns (candidates) of (T, M) arrays.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def nrmse(sim: np.ndarray, obs: np.ndarray) -> np.ndarray:
    """Column-wise normalised RMSE of ``sim`` (T, M) against ``obs`` (T,) or (T, M)."""
    obs = obs.reshape(len(obs), -1)
    rmse = np.sqrt(np.mean((sim - obs) ** 2, axis=0))
    scale = np.sqrt(np.mean(obs**2, axis=0))
    return rmse / np.maximum(scale, 1e-9)


@dataclass(frozen=True)
class Objective:
    """Weighted NRMSE of spacing and speed plus a collision penalty (dimensionless)."""

    spacing_weight: float = 1.0
    speed_weight: float = 1.0
    collision_penalty: float = 10.0

    def parts(self, gap_sim, v_sim, gap_obs, v_obs) -> dict[str, np.ndarray]:
        """NRMSE of spacing and speed and the colliding fraction, per column."""
        return {
            "nrmse_spacing": nrmse(gap_sim, gap_obs),
            "nrmse_speed": nrmse(v_sim, v_obs),
            "collision_fraction": np.mean(gap_sim < 0.0, axis=0),
        }

    def combine(self, parts: dict[str, np.ndarray]) -> np.ndarray:
        cost = (self.spacing_weight * parts["nrmse_spacing"]
                + self.speed_weight * parts["nrmse_speed"])
        frac = parts["collision_fraction"]
        return cost + np.where(frac > 0, self.collision_penalty * (1.0 + frac), 0.0)

    def __call__(self, gap_sim, v_sim, gap_obs, v_obs) -> np.ndarray:
        return self.combine(self.parts(gap_sim, v_sim, gap_obs, v_obs))

    def describe(self) -> dict:
        return asdict(self) | {"formula": "spacing_weight*NRMSE(gap) + speed_weight*NRMSE(speed)"}
