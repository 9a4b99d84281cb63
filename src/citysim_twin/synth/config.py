"""Settings of a synthetic recording: the scenario's ``[synthesize]`` section, validated.

Owns the *known distributions* the ground truth is drawn from (vehicle mix, dimensions, IDM
parameters), the demand (turning-movement volumes at an intersection, origin–destination flows on
a freeway with weaving) and the measurement-noise model. No SUMO here: plain data.

Units: volumes and flows [veh/h]; lengths [m]; accelerations [m/s²]; times [s]; angles [deg].
A distribution is written ``[mean, sd, min, max]`` (truncated normal) or a single number (fixed).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any

from citysim_twin.errors import ScenarioError
from citysim_twin.scenario import Scenario
from citysim_twin.scenario.schema import (
    NON_NEGATIVE,
    POSITIVE,
    Check,
    Problems,
    read_table,
    setting,
)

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
SECTION = "synthesize"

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


def _is_distribution(dist: Any) -> bool:
    """A number, or [mean, sd, min, max] with min <= mean <= max and sd >= 0."""
    if isinstance(dist, (int, float)) and not isinstance(dist, bool):
        return True
    if not (isinstance(dist, list) and len(dist) == 4
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in dist)):
        return False
    mean, sd, lo, hi = dist
    return bool(sd >= 0 and lo <= mean <= hi)


RATE = Check(">= 0 and < 0.5", lambda v: 0 <= v < 0.5)
DISTRIBUTION = Check("a number or [mean, sd, min, max] with sd >= 0 and min <= mean <= max",
                     _is_distribution)
DEFAULT_MIX = {"car": 0.7, "suv": 0.22, "truck": 0.05, "bus": 0.03}


@dataclass(frozen=True)
class NoiseModel:
    """Measurement realism added to the written CSV (the ground truth stays noise-free).

    ``position_sigma_m`` per-axis σ of the box-centre jitter [m]; ``heading_sigma_deg`` [deg];
    ``size_sigma_m`` σ of the measured box length/width [m]; ``speed_sigma_mps`` [m/s];
    ``dropped_frame_rate`` probability that a whole frame is missing from the file;
    ``dropped_row_rate`` probability that one vehicle is missed in one frame.
    """

    position_sigma_m: float = setting(0.10, doc="per-axis σ of the box-centre jitter", unit="m",
                                      check=NON_NEGATIVE)
    heading_sigma_deg: float = setting(0.5, doc="σ of the heading", unit="deg", check=NON_NEGATIVE)
    size_sigma_m: float = setting(0.03, doc="σ of the measured box length and width", unit="m",
                                  check=NON_NEGATIVE)
    speed_sigma_mps: float = setting(0.05, doc="σ of the speed", unit="m/s", check=NON_NEGATIVE)
    dropped_frame_rate: float = setting(0.002, doc="probability that a whole frame is missing",
                                        check=RATE)
    dropped_row_rate: float = setting(0.002, doc="probability that one vehicle is missed in one "
                                      "frame", check=RATE)

    @classmethod
    def off(cls) -> NoiseModel:
        return cls(position_sigma_m=0.0, heading_sigma_deg=0.0, size_sigma_m=0.0,
                   speed_sigma_mps=0.0, dropped_frame_rate=0.0, dropped_row_rate=0.0)

    @property
    def is_off(self) -> bool:
        return all(v == 0 for v in asdict(self).values())

    def describe(self) -> dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class SynthConfig:
    """Everything that decides a synthetic recording (with the seed, it fixes the bytes).

    Read from the scenario's ``[synthesize]`` section; intersections need ``volumes``, freeways
    ``flows``. A distribution is ``[mean, sd, min, max]`` (truncated normal) or one number.
    """

    kind: str = setting(doc="the site's kind (from [site])", toml=False)  # "intersection" | "freeway"
    seed: int = setting(20240611, doc="seed of every random draw")
    minutes: float = setting(10.0, doc="length of the recording", unit="min", check=POSITIVE)
    warmup_s: float = setting(120.0, doc="simulated before frame 0 so the site is loaded", unit="s",
                              check=NON_NEGATIVE)
    segment_minutes: float = setting(10.0, doc="length of one <Name>-NN.csv file", unit="min",
                                     check=POSITIVE)
    demand_scale: float = setting(1.0, doc="factor on every volume and flow", check=POSITIVE)
    volumes: dict[str, dict[str, float]] = setting(
        {}, doc="intersection: turning-movement volumes per approach (the side vehicles arrive "
        "FROM) and movement", unit="veh/h", check=NON_NEGATIVE, keys=(APPROACHES, MOVEMENTS))
    flows: dict[str, dict[str, float]] = setting(
        {}, doc="freeway: origin-destination flows per carriageway (travel direction)",
        unit="veh/h", check=NON_NEGATIVE, keys=(CARRIAGEWAYS, WEAVE_FLOWS))
    mix: dict[str, float] = setting(DEFAULT_MIX, doc="vehicle class shares, summing to 1",
                                    check=NON_NEGATIVE, keys=(VEHICLE_CLASSES,))
    dimensions: dict[str, dict[str, Any]] = setting(
        {}, doc="per class, override of the built-in length/width distributions", unit="m",
        check=DISTRIBUTION, keys=(VEHICLE_CLASSES, ("length", "width")),
        default_text="built-in per class")
    idm: dict[str, dict[str, Any]] = setting(
        {}, doc="per class, override of the built-in IDM parameter distributions",
        check=DISTRIBUTION, keys=(VEHICLE_CLASSES, IDM_PARAMS), default_text="built-in per class")
    lane_change: dict[str, float] = setting({}, doc="LC2013 lane-change parameters (lcSigma is "
                                            "always 0)", check=NON_NEGATIVE)
    noise: NoiseModel = setting(NoiseModel(), doc="measurement noise of the written CSV")
    sample_seconds: float = setting(60.0, doc="length of the bundled short sample", unit="s",
                                    check=POSITIVE)
    sample_demand_scale: float = setting(1.0, doc="demand factor of the bundled short sample",
                                         check=POSITIVE)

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
    if not sec:
        raise ScenarioError(
            f"{scenario.path}: site '{scenario.name}' has no synthesize section, so no synthetic "
            "recording can be generated for it"
        )
    problems = Problems(scenario.path, "synthesize section")
    cfg = read_table(SynthConfig, sec, SECTION, problems, given={"kind": scenario.kind})
    if cfg is not None:
        if scenario.kind == "intersection" and not sec.get("volumes"):
            problems.add(SECTION, "volumes", "turning-movement volumes [veh/h] per approach are required")
        if scenario.kind != "intersection" and not sec.get("flows"):
            problems.add(SECTION, "flows", "mainline/ramp flows [veh/h] per carriageway are required")
        if cfg.mix and abs(sum(cfg.mix.values()) - 1.0) > 1e-6:
            problems.add(SECTION, "mix", f"the mix shares must sum to 1, got {sum(cfg.mix.values()):.4f}")
    problems.raise_if_any()
    assert cfg is not None
    return replace(cfg, dimensions=_with_defaults(DEFAULT_DIMENSIONS, cfg.dimensions),
                   idm=_with_defaults(DEFAULT_IDM, cfg.idm))


def _with_defaults(defaults: dict[str, dict[str, Any]], given: dict[str, dict[str, Any]]
                   ) -> dict[str, dict[str, Any]]:
    """Every vehicle class's built-in table with the scenario's overrides applied."""
    return {c: dict(defaults[c]) | given.get(c, {}) for c in VEHICLE_CLASSES}
