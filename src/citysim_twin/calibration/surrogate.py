"""Exact numpy surrogate of SUMO's IDM follower (semi-implicit Euler, SUMO 1.2x ``MSCFModel_IDM``).

It integrates one follower behind a replayed leader on one lane, step for step as SUMO does:
``_v`` (IDM acceleration with SUMO's ``stepping`` sub-iterations, the net gap floored at
``NUMERICAL_EPS``), capped by the desired speed ``maxSpeed`` as in ``planMove``, then
``finalizeSpeed`` (deceleration bounded by ``decel``/``emergencyDecel``), then ``x += v·dt``.
The follower reacts to the leader's state of the previous step (SUMO plans all moves before
executing them).
Agreement with SUMO itself is a test (``tests/test_calibration_surrogate.py``).

Everything is vectorised over columns: one column = one (pair, parameter vector) combination,
so a whole differential-evolution population runs in one call.
"""

from __future__ import annotations

import numpy as np

NUMERICAL_EPS = 0.001
"""SUMO's NUMERICAL_EPS [m, m/s]"""


def idm_iterations(dt: float, stepping: float = 0.25) -> int:
    """SUMO's IDM sub-steps per simulation step: ``max(1, int(dt / stepping + 0.5))``."""
    return max(1, int(dt / stepping + 0.5))


def simulate_idm(
    leader_rear: np.ndarray,
    leader_speed: np.ndarray,
    x0: np.ndarray,
    v0: np.ndarray,
    params: dict[str, np.ndarray | float],
    dt: float,
    n_steps: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Follower front position [m] and speed [m/s] at every step, shape (T, M).

    ``leader_rear`` / ``leader_speed``: leader rear-bumper position [m] and speed [m/s] on the
    same axis, shape (T, M) or (T, 1) (broadcast). ``x0``, ``v0``: follower front position and
    speed at step 0, shape (M,) or scalar. ``params``: IDM vType attributes ``accel``, ``decel``
    [m/s²], ``tau`` [s], ``minGap`` [m], ``maxSpeed`` [m/s], ``delta`` [-], ``emergencyDecel``
    [m/s²], each scalar or (M,). ``dt`` [s] is the simulation step.
    """
    T = leader_rear.shape[0] if n_steps is None else int(n_steps)
    M = max(np.size(x0), leader_rear.shape[1], *(np.size(v) for v in params.values()))
    p = {k: np.broadcast_to(np.asarray(v, float), (M,)) for k, v in params.items()}
    a, b, tau, min_gap = p["accel"], p["decel"], p["tau"], p["minGap"]
    vmax, delta, emergency = p["maxSpeed"], p.get("delta", np.full(M, 4.0)), p["emergencyDecel"]
    two_sqrt_ab = 2.0 * np.sqrt(a * b)
    des_speed = np.maximum(NUMERICAL_EPS, vmax)
    comfortable = np.maximum(b, np.minimum(emergency, 1.5)) * dt
    emergency_dv = emergency * dt
    a_dt = a * dt
    quartic = bool(np.all(delta == 4.0))  # SUMO's default: exact products, no pow()
    n_iter = idm_iterations(dt)
    sub_dt = dt / n_iter

    x = np.empty((T, M))
    v = np.empty((T, M))
    x[0] = x0
    v[0] = v0
    xk = x[0].copy()
    vk = v[0].copy()
    for k in range(T - 1):
        vl = leader_speed[k]
        gap = leader_rear[k] - xk  # SUMO: gap2pred + minGap (respectMinGap)
        vn = vk
        for _ in range(n_iter):
            s = np.maximum(0.0, vn * tau + vn * (vn - vl) / two_sqrt_ab) + min_gap
            gap = np.maximum(NUMERICAL_EPS, gap)
            r = vn / des_speed
            if quartic:
                r = r * r
                free = r * r
            else:
                free = np.power(r, delta)
            acc = a * (1.0 - free - (s * s) / (gap * gap))
            vn = np.maximum(0.0, vn + acc * sub_dt)
            if n_iter > 1:
                gap = gap - np.maximum(0.0, (vn - vl) * sub_dt)
        vn = np.minimum(vn, vmax)  # planMove starts from the vehicle's maximum lane speed
        # MSCFModel::finalizeSpeed: deceleration and speed bounds
        v_min = np.minimum(
            np.maximum(vk - comfortable, 0.0),
            np.maximum(vn, np.maximum(vk - emergency_dv, 0.0)),
        )
        v_max = np.minimum(np.minimum(vk + ((vmax - vk) / dt) * dt, vk + a_dt), vmax)
        v_max = np.maximum(v_min, v_max)
        vk = np.minimum(np.maximum(vn, v_min), v_max)
        xk = xk + vk * dt
        x[k + 1] = xk
        v[k + 1] = vk
    return x, v
