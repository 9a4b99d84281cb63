"""Car-following models that can be calibrated: parameters with SUMO names, units and bounds.

A :class:`ModelSpec` says which SUMO ``carFollowModel`` it is, which vType attributes are fitted
(with search bounds), which are pinned for calibration (noise terms off, ``sigma`` 0,
``speedDev`` 0 — see docs/sumo_notes.md) and whether an exact numpy surrogate exists
(:mod:`citysim_twin.calibration.surrogate`, IDM only). No SUMO import here.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from citysim_twin.errors import UserInputError


@dataclass(frozen=True)
class ParamSpec:
    """One fitted vType attribute: SUMO name, unit, search bounds and a typical value."""

    name: str
    unit: str
    lower: float
    upper: float
    default: float
    description: str


@dataclass(frozen=True)
class ModelSpec:
    """A calibratable car-following model."""

    name: str  # CLI name: idm | eidm | krauss
    sumo_model: str  # vType carFollowModel attribute
    params: tuple[ParamSpec, ...]
    fixed: dict[str, float] = field(default_factory=dict)
    has_surrogate: bool = False

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    @property
    def bounds(self) -> list[tuple[float, float]]:
        return [(p.lower, p.upper) for p in self.params]

    def as_attrs(self, x: np.ndarray | list[float]) -> dict[str, float]:
        """vType attributes (fitted + fixed) for one parameter vector ``x`` (order of ``names``)."""
        attrs = {p.name: float(v) for p, v in zip(self.params, x)}
        return attrs | dict(self.fixed)

    def describe(self) -> dict:
        return {
            "name": self.name,
            "carFollowModel": self.sumo_model,
            "fixed": dict(self.fixed),
            "surrogate": "numpy (exact)" if self.has_surrogate else "none: SUMO-in-the-loop",
            "params": {
                p.name: {"unit": p.unit, "bounds": [p.lower, p.upper], "description": p.description}
                for p in self.params
            },
        }


_ACCEL = ParamSpec("accel", "m/s^2", 0.3, 4.0, 1.5, "maximum (IDM: comfortable) acceleration")
_DECEL = ParamSpec("decel", "m/s^2", 0.5, 6.0, 2.5, "comfortable deceleration")
_TAU = ParamSpec("tau", "s", 0.3, 3.0, 1.2, "desired time headway (Krauss: reaction time)")
_MINGAP = ParamSpec("minGap", "m", 0.3, 6.0, 2.0, "standstill gap, rear bumper to front bumper")
_SPEED = ParamSpec("maxSpeed", "m/s", 4.0, 40.0, 15.0, "desired (free-flow) speed")
_EMERGENCY = 9.0  # [m/s^2] the vType emergencyDecel used for calibration (SUMO passenger default)

MODELS: dict[str, ModelSpec] = {
    "idm": ModelSpec(
        name="idm",
        sumo_model="IDM",
        params=(_ACCEL, _DECEL, _TAU, _MINGAP, _SPEED),
        fixed={"delta": 4.0, "emergencyDecel": _EMERGENCY, "speedDev": 0.0, "speedFactor": 1.0},
        has_surrogate=True,
    ),
    "eidm": ModelSpec(
        name="eidm",
        sumo_model="EIDM",
        params=(_ACCEL, _DECEL, _TAU, _MINGAP, _SPEED),
        fixed={
            "delta": 4.0, "emergencyDecel": _EMERGENCY, "speedDev": 0.0, "speedFactor": 1.0,
            # noise and driver-state terms off: calibration runs must be repeatable
            "sigmaleader": 0.0, "sigmagap": 0.0, "sigmaerror": 0.0,
        },
    ),
    "krauss": ModelSpec(
        name="krauss",
        sumo_model="Krauss",
        params=(_ACCEL, _DECEL, _TAU, _MINGAP, _SPEED),
        fixed={"sigma": 0.0, "emergencyDecel": _EMERGENCY, "speedDev": 0.0, "speedFactor": 1.0},
    ),
}


def get_model(name: str) -> ModelSpec:
    """The model called ``name`` (case-insensitive); ``UserInputError`` naming the choices."""
    key = str(name).lower()
    if key not in MODELS:
        raise UserInputError(
            f"unknown car-following model {name!r}; choose one of {', '.join(MODELS)}"
        )
    return MODELS[key]
