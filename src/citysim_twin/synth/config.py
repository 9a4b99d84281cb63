"""Settings of a synthetic recording: the scenario's ``[synthesize]`` section, validated.

Owns the *known distributions* the ground truth is drawn from (vehicle mix, dimensions, IDM
parameters), the demand (turning-movement volumes at an intersection, origin–destination flows on
a freeway with weaving) and the measurement-noise model. No SUMO here: plain data.

Units: volumes and flows [veh/h]; lengths [m]; accelerations [m/s²]; times [s]; angles [deg].
A distribution is written ``[mean, sd, min, max]`` (truncated normal) or a single number (fixed).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from typing import Any

from citysim_twin.errors import ScenarioError
from citysim_twin.scenario import Scenario

APPROACHES = ("N", "E", "S", "W")
"""Intersection legs, named by the side vehicles arrive FROM (compass)."""
MOVEMENTS = ("left", "through", "right")
CARRIAGEWAYS = ("NB", "EB", "SB", "WB")
"""Freeway carriageways, named by travel direction (compass)."""
WEAVE_FLOWS = ("main_main", "main_off", "on_main", "on_off")
"""Freeway OD classes per carriageway: mainline/on-ramp origin × mainline/off-ramp destination."""
VEHICLE_CLASSES = ("car", "suv", "truck", "bus")
SUMO_VCLASS = {"car": "passenger", "suv": "passenger", "truck": "truck", "bus": "bus"}
IDM_PARAMS = ("accel", "decel", "tau", "minGap", "delta", "speedFactor")

# Known distributions (ground truth). [mean, sd, min, max]
DEFAULT_DIMENSIONS: dict[str, dict[str, list[float]]] = {
    "car": {"length": [4.6, 0.30, 3.8, 5.3], "width": [1.82, 0.07, 1.65, 2.0]},
    "suv": {"length": [5.0, 0.30, 4.4, 5.8], "width": [1.97, 0.07, 1.8, 2.15]},
    "truck": {"length": [9.5, 2.00, 6.5, 13.0], "width": [2.45, 0.05, 2.3, 2.6]},
    "bus": {"length": [12.0, 0.40, 10.5, 13.0], "width": [2.55, 0.03, 2.45, 2.6]},
}
DEFAULT_IDM: dict[str, dict[str, list[float] | float]] = {
    "car": {"accel": [1.6, 0.35, 0.8, 2.8], "decel": [2.2, 0.4, 1.3, 3.5],
            "tau": [1.2, 0.25, 0.6, 2.0], "minGap": [2.0, 0.4, 1.0, 3.2], "delta": 4.0,
            "speedFactor": [1.0, 0.08, 0.8, 1.2]},
    "suv": {"accel": [1.5, 0.3, 0.8, 2.6], "decel": [2.1, 0.4, 1.3, 3.3],
            "tau": [1.25, 0.25, 0.6, 2.0], "minGap": [2.1, 0.4, 1.0, 3.2], "delta": 4.0,
            "speedFactor": [1.0, 0.08, 0.8, 1.2]},
    "truck": {"accel": [0.9, 0.2, 0.5, 1.5], "decel": [1.8, 0.3, 1.0, 2.8],
              "tau": [1.5, 0.3, 0.9, 2.4], "minGap": [2.5, 0.4, 1.5, 3.5], "delta": 4.0,
              "speedFactor": [0.92, 0.05, 0.8, 1.05]},
    "bus": {"accel": [0.9, 0.15, 0.6, 1.3], "decel": [1.7, 0.25, 1.0, 2.5],
            "tau": [1.5, 0.25, 1.0, 2.2], "minGap": [2.5, 0.3, 1.8, 3.3], "delta": 4.0,
            "speedFactor": [0.92, 0.04, 0.82, 1.02]},
}


@dataclass(frozen=True)
class NoiseModel:
    """Measurement realism added to the written CSV (the ground truth stays noise-free).

    ``position_sigma_m`` per-axis σ of the box-centre jitter [m]; ``heading_sigma_deg`` [deg];
    ``size_sigma_m`` σ of the measured box length/width [m]; ``speed_sigma_mps`` [m/s];
    ``dropped_frame_rate`` probability that a whole frame is missing from the file;
    ``dropped_row_rate`` probability that one vehicle is missed in one frame.
    """

    position_sigma_m: float = 0.10
    heading_sigma_deg: float = 0.5
    size_sigma_m: float = 0.03
    speed_sigma_mps: float = 0.05
    dropped_frame_rate: float = 0.002
    dropped_row_rate: float = 0.002

    @classmethod
    def off(cls) -> NoiseModel:
        return cls(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)

    @property
    def is_off(self) -> bool:
        return all(v == 0 for v in asdict(self).values())

    def describe(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides a synthetic recording (with the seed, it fixes the bytes)."""

    kind: str  # "intersection" | "freeway"
    seed: int = 20240611
    minutes: float = 10.0
    warmup_s: float = 120.0
    segment_minutes: float = 10.0
    demand_scale: float = 1.0
    volumes: dict[str, dict[str, float]] = field(default_factory=dict)
    flows: dict[str, dict[str, float]] = field(default_factory=dict)
    mix: dict[str, float] = field(default_factory=dict)
    dimensions: dict[str, dict[str, Any]] = field(default_factory=dict)
    idm: dict[str, dict[str, Any]] = field(default_factory=dict)
    lane_change: dict[str, float] = field(default_factory=dict)
    noise: NoiseModel = NoiseModel()
    sample_seconds: float = 60.0
    sample_demand_scale: float = 1.0

    def with_options(
        self, *, minutes: float | None = None, seed: int | None = None,
        noise: NoiseModel | None = None, demand_scale: float | None = None,
    ) -> SynthConfig:
        """A copy with command-line overrides applied (``None`` keeps the scenario's value)."""
        changes: dict[str, Any] = {}
        if minutes is not None:
            if not minutes > 0:
                raise ScenarioError(f"--minutes must be positive, got {minutes}")
            changes["minutes"] = float(minutes)
        if seed is not None:
            changes["seed"] = int(seed)
        if noise is not None:
            changes["noise"] = noise
        if demand_scale is not None:
            if not demand_scale > 0:
                raise ScenarioError(f"demand scale must be positive, got {demand_scale}")
            changes["demand_scale"] = float(demand_scale)
        return replace(self, **changes)

    def describe(self) -> dict[str, Any]:
        out = asdict(self)
        out["noise"] = self.noise.describe()
        return out


def parse_noise(text: str, base: NoiseModel | None = None) -> NoiseModel:
    """``--noise`` value: ``default``, ``off``, or a box-centre σ in metres (others scaled)."""
    base = base or NoiseModel()
    t = str(text).strip().lower()
    if t in ("default", "on"):
        return base
    if t in ("off", "none", "0", "0.0"):
        return NoiseModel.off()
    try:
        sigma = float(t)
    except ValueError:
        raise ScenarioError(
            f"--noise must be 'default', 'off' or a box-centre sigma in metres, got {text!r}"
        ) from None
    if sigma < 0:
        raise ScenarioError(f"--noise sigma must be >= 0, got {sigma}")
    return replace(base, position_sigma_m=sigma)


def load_synth_config(scenario: Scenario) -> SynthConfig:
    """The scenario's ``[synthesize]`` section, validated (all problems reported at once)."""
    sec = scenario.section("synthesize")
    where = f"{scenario.path}, section synthesize"
    if not sec:
        raise ScenarioError(
            f"{scenario.path}: site '{scenario.name}' has no synthesize section, so no synthetic "
            "recording can be generated for it"
        )
    problems: list[str] = []

    def number(d: dict, key: str, default: float, *, positive: bool = False, ctx: str = "") -> float:
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            problems.append(f"{ctx}{key} = {v!r} must be a number")
            return default
        if v < 0 or (positive and v == 0):
            problems.append(f"{ctx}{key} = {v!r} must be {'positive' if positive else '>= 0'}")
            return default
        return float(v)

    kind = scenario.kind
    volumes: dict[str, dict[str, float]] = {}
    flows: dict[str, dict[str, float]] = {}
    if kind == "intersection":
        volumes = _rate_table(sec, "volumes", APPROACHES, MOVEMENTS, number, problems)
        if not volumes:
            problems.append("volumes: turning-movement volumes [veh/h] per approach are required")
    else:
        flows = _rate_table(sec, "flows", CARRIAGEWAYS, WEAVE_FLOWS, number, problems)
        if not flows:
            problems.append("flows: mainline/ramp flows [veh/h] per carriageway are required")

    mix_raw = sec.get("mix", {"car": 0.7, "suv": 0.22, "truck": 0.05, "bus": 0.03})
    mix = {}
    for cls_, share in mix_raw.items():
        if cls_ not in VEHICLE_CLASSES:
            problems.append(f"mix.{cls_}: vehicle class must be one of {VEHICLE_CLASSES}")
            continue
        mix[cls_] = number(mix_raw, cls_, 0.0, ctx="mix.")
    if mix and abs(sum(mix.values()) - 1.0) > 1e-6:
        problems.append(f"mix shares must sum to 1, got {sum(mix.values()):.4f}")

    dims = {c: dict(DEFAULT_DIMENSIONS[c]) for c in VEHICLE_CLASSES}
    idm = {c: dict(DEFAULT_IDM[c]) for c in VEHICLE_CLASSES}
    for table, name, allowed in ((dims, "dimensions", ("length", "width")), (idm, "idm", IDM_PARAMS)):
        for cls_, params in sec.get(name, {}).items():
            if cls_ not in VEHICLE_CLASSES:
                problems.append(f"{name}.{cls_}: vehicle class must be one of {VEHICLE_CLASSES}")
                continue
            for key, dist in params.items():
                if key not in allowed:
                    problems.append(f"{name}.{cls_}.{key}: must be one of {allowed}")
                    continue
                err = _check_distribution(dist)
                if err:
                    problems.append(f"{name}.{cls_}.{key} = {dist!r}: {err}")
                else:
                    table[cls_][key] = dist

    noise_raw = sec.get("noise", {})
    noise_kw = {}
    for key, default in asdict(NoiseModel()).items():
        noise_kw[key] = number(noise_raw, key, default, ctx="noise.")
    for key in noise_raw:
        if key not in noise_kw:
            problems.append(f"noise.{key}: unknown (known: {', '.join(noise_kw)})")
    for key in ("dropped_frame_rate", "dropped_row_rate"):
        if noise_kw[key] >= 0.5:
            problems.append(f"noise.{key} = {noise_kw[key]} must be < 0.5")

    lane_change = {}
    for key, v in sec.get("lane_change", {}).items():
        lane_change[str(key)] = number(sec["lane_change"], key, 0.0, ctx="lane_change.")

    cfg = SynthConfig(
        kind=kind,
        seed=int(number(sec, "seed", 20240611)),
        minutes=number(sec, "minutes", 10.0, positive=True),
        warmup_s=number(sec, "warmup_s", 120.0),
        segment_minutes=number(sec, "segment_minutes", 10.0, positive=True),
        demand_scale=number(sec, "demand_scale", 1.0, positive=True),
        volumes=volumes,
        flows=flows,
        mix=mix,
        dimensions=dims,
        idm=idm,
        lane_change=lane_change,
        noise=NoiseModel(**noise_kw),
        sample_seconds=number(sec, "sample_seconds", 60.0, positive=True),
        sample_demand_scale=number(sec, "sample_demand_scale", 1.0, positive=True),
    )
    if problems:
        raise ScenarioError(f"{where}: invalid settings:\n  " + "\n  ".join(problems))
    return cfg


def _rate_table(sec: dict, name: str, outer: tuple, inner: tuple, number, problems: list) -> dict:
    """A two-level table of rates [veh/h], e.g. ``volumes.N.left``; unknown keys are problems."""
    table: dict[str, dict[str, float]] = {}
    for group, rates in sec.get(name, {}).items():
        if group not in outer or not isinstance(rates, dict):
            problems.append(f"{name}.{group}: must be a table named one of {', '.join(outer)}")
            continue
        table[group] = {}
        for key in rates:
            if key not in inner:
                problems.append(f"{name}.{group}.{key}: must be one of {', '.join(inner)}")
                continue
            table[group][key] = number(rates, key, 0.0, ctx=f"{name}.{group}.")
    return table


def _check_distribution(dist: Any) -> str | None:
    """None when ``dist`` is a number or [mean, sd, min, max] with min <= mean <= max, sd >= 0."""
    if isinstance(dist, (int, float)) and not isinstance(dist, bool):
        return None
    if not (isinstance(dist, list) and len(dist) == 4
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in dist)):
        return "must be a number or [mean, sd, min, max]"
    mean, sd, lo, hi = dist
    if sd < 0 or not lo <= mean <= hi:
        return "needs sd >= 0 and min <= mean <= max"
    return None
