"""The sweep spec (``SWEEP.toml``): factors, their levels, seeds and the design.

Read and checked in one pass (collect-then-raise: every problem names the spec file and the
TOML key, e.g. ``factors.signal.levels[1].clearance_extra_s.NBX``), before any run starts. The
format is in ``docs/sweep.md``::

    [sweep]
    duration_s = 120              # of each run, from the recording's start [s] (default: all)
    seeds = [1, 2, 3, 4, 5]
    design = "full_factorial"     # or "list" (then [[runs]] tables name one level per factor)

    [[factors.signal.levels]]
    name = "recorded"
    program = "recorded"          # recorded | fixed_time | actuated

    [[factors.signal.levels]]
    name = "red_plus_2s"
    program = "recorded"
    clearance_extra_s = { ALL = 2.0 }

The first level of a factor is its baseline unless ``baseline = "NAME"`` says otherwise.
A factor left out runs at its default level (recorded signals, observed demand, SUMO's default
vTypes, no AV share).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from itertools import product
from pathlib import Path
from typing import Any

from citysim_twin.errors import DataValidationError, Problem

FACTORS = ("signal", "demand", "vtypes", "av_share")
"""The factors a spec may name (``[factors.<name>]``)."""
PROGRAMS = ("recorded", "fixed_time", "actuated")
APPROACHES = ("NB", "EB", "SB", "WB")
ALL = "ALL"
LEVEL_KEYS: dict[str, tuple[str, ...]] = {
    "signal": ("name", "program", "cycle_scale", "split_extra_s", "clearance_extra_s"),
    "demand": ("name", "scale", "shift_max_s"),
    "vtypes": ("name", "source", "file", "calibration_report", "draw"),
    "av_share": ("name", "share", "vtype_id", "vtype", "vtype_file"),
}
SWEEP_KEYS = ("name", "duration_s", "seeds", "design", "step_frames")
VTYPE_SOURCES = ("defaults", "calibrated", "bootstrap")
DEFAULT_SHIFT_MAX_S = 30.0
"""Largest time shift [s] of a duplicated vehicle (uniform in ±shift_max_s)."""
DEFAULT_AV_VTYPE: dict[str, str | float] = {
    "carFollowModel": "ACC", "tau": 0.6, "accel": 2.0, "decel": 3.5, "sigma": 0.0,
    "minGap": 2.0, "speedFactor": 1.0, "speedDev": 0.0,
}
"""The AV model of an ``av_share`` level without its own vType: SUMO's ACC, short headway."""
MAX_RUNS = 100_000
MAX_SEED = 2**31 - 1
"""Largest seed: SUMO's ``--seed`` is a C int."""
MAX_NAME = 64
"""Longest level name [characters] (it labels report rows and plots)."""


@dataclass(frozen=True)
class Level:
    """One level of one factor: its name and its settings (spec keys, paths resolved)."""

    factor: str
    name: str
    settings: dict[str, Any] = field(default_factory=dict)
    key: str = ""  # where it was defined in the spec (messages)


DEFAULT_LEVELS: dict[str, Level] = {
    "signal": Level("signal", "recorded", {"program": "recorded"}),
    "demand": Level("demand", "observed", {"scale": {ALL: 1.0}, "shift_max_s": DEFAULT_SHIFT_MAX_S}),
    "vtypes": Level("vtypes", "defaults", {"source": "defaults"}),
    "av_share": Level("av_share", "none", {"share": 0.0}),
}


@dataclass(frozen=True)
class Factor:
    name: str
    levels: tuple[Level, ...]
    baseline: str

    def level(self, name: str) -> Level:
        return next(lv for lv in self.levels if lv.name == name)


@dataclass(frozen=True)
class RunPoint:
    """One run of the design: a level of every factor and a seed; ``run_id`` its index."""

    run_id: int
    levels: dict[str, Level]
    seed: int


@dataclass(frozen=True)
class SweepSpec:
    path: Path
    name: str
    factors: dict[str, Factor]  # every factor of FACTORS (defaults where the spec has none)
    seeds: tuple[int, ...]
    design: str
    duration_s: float | None
    step_frames: int
    runs: tuple[RunPoint, ...]

    @property
    def varied(self) -> list[str]:
        """Factors with more than one level (the ones the report compares)."""
        return [f for f in FACTORS if len(self.factors[f].levels) > 1]

    def describe(self) -> dict:
        return {"file": str(self.path), "name": self.name, "design": self.design,
                "duration_s": self.duration_s, "step_frames": self.step_frames,
                "seeds": list(self.seeds), "runs": len(self.runs),
                "factors": {f: {"baseline": fac.baseline,
                                "levels": {lv.name: _jsonable(lv.settings) for lv in fac.levels}}
                            for f, fac in self.factors.items()}}


def _short(value: Any, limit: int = 120) -> str:
    """``repr(value)`` cut to ``limit`` characters (a message must not echo a 10 MB value)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


def _jsonable(settings: dict) -> dict:
    return {k: (str(v) if isinstance(v, Path) else v) for k, v in settings.items()}


class _Checker:
    def __init__(self, path: Path):
        self.path = path
        self.problems: list[Problem] = []

    def bad(self, key: str, message: str) -> None:
        self.problems.append(Problem(str(self.path), f"key '{key}': {message}"))

    def number(self, key: str, value: Any, lo: float, hi: float = math.inf, *,
               lo_open: bool = False) -> float | None:
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            self.bad(key, f"must be a number, got {_short(value)}")
            return None
        v = float(value)
        if v < lo or (lo_open and v == lo) or v > hi:
            bound = f"{'>' if lo_open else '>='} {lo:g}" + (f" and <= {hi:g}" if hi < math.inf else "")
            self.bad(key, f"must be {bound}, got {_short(value)}")
            return None
        return v


def load_spec(path: str | Path, *, movements: tuple[str, ...] = ()) -> SweepSpec:
    """Read and check a sweep spec; ``movements`` are the site's signal movements (``NBL``…),
    against which per-movement signal changes are checked. ``DataValidationError`` lists every
    problem (file and key)."""
    path = Path(path)
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DataValidationError([Problem(str(path), "sweep spec not found (--spec)")]) from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise DataValidationError([Problem(str(path), f"not a readable TOML file: {exc}")]) from None
    chk = _Checker(path)
    for key in raw:
        if key not in ("sweep", "factors", "runs"):
            chk.bad(key, "unknown table (expected [sweep], [factors.*], [[runs]])")
    sweep = raw.get("sweep", {})
    if not isinstance(sweep, dict):
        chk.bad("sweep", "must be a table")
        sweep = {}
    for key in sweep:
        if key not in SWEEP_KEYS:
            chk.bad(f"sweep.{key}", f"unknown key (expected one of {', '.join(SWEEP_KEYS)})")
    name = str(sweep.get("name", path.stem))
    duration = sweep.get("duration_s")
    if duration is not None:
        duration = chk.number("sweep.duration_s", duration, 0.0, lo_open=True)
    step_frames = sweep.get("step_frames", 3)
    if isinstance(step_frames, bool) or not isinstance(step_frames, int) or step_frames < 1:
        chk.bad("sweep.step_frames", f"must be an integer >= 1, got {_short(step_frames)}")
        step_frames = 3
    seeds = sweep.get("seeds", [42])
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = [seeds]
    if (not isinstance(seeds, list) or not seeds
            or any(isinstance(s, bool) or not isinstance(s, int) or not 0 <= s <= MAX_SEED
                   for s in seeds)):
        chk.bad("sweep.seeds", f"must be a list of integers 0 ... {MAX_SEED} (SUMO's --seed), "
                f"got {_short(seeds)}")
        seeds = [42]
    elif len(set(seeds)) != len(seeds):
        chk.bad("sweep.seeds", f"has repeated seeds: {seeds}")
    design = sweep.get("design", "full_factorial")
    if design not in ("full_factorial", "list"):
        chk.bad("sweep.design", f"must be 'full_factorial' or 'list', got {_short(design)}")
    factors_raw = raw.get("factors", {})
    if not isinstance(factors_raw, dict):
        chk.bad("factors", "must be a table of factors")
        factors_raw = {}
    factors: dict[str, Factor] = {}
    for fname in factors_raw:
        if fname not in FACTORS:
            chk.bad(f"factors.{fname}", f"unknown factor (known: {', '.join(FACTORS)})")
    for fname in FACTORS:
        if fname in factors_raw:
            fac = _factor(chk, fname, factors_raw[fname], path.parent, movements)
            if fac is not None:
                factors[fname] = fac
        else:
            default = DEFAULT_LEVELS[fname]
            factors[fname] = Factor(fname, (default,), default.name)
    runs: list[RunPoint] = []
    if not chk.problems:
        runs = _design(chk, design, raw.get("runs"), factors, [int(s) for s in seeds])
    if chk.problems:
        raise DataValidationError(chk.problems)
    return SweepSpec(path, name, factors, tuple(int(s) for s in seeds), design,
                     None if duration is None else float(duration), int(step_frames), tuple(runs))


def _factor(chk: _Checker, fname: str, raw: Any, base: Path, movements) -> Factor | None:
    key = f"factors.{fname}"
    if not isinstance(raw, dict):
        chk.bad(key, "must be a table with 'levels'")
        return None
    for k in raw:
        if k not in ("levels", "baseline"):
            chk.bad(f"{key}.{k}", "unknown key (expected 'levels' and optionally 'baseline')")
    levels_raw = raw.get("levels")
    if not isinstance(levels_raw, list) or not levels_raw:
        chk.bad(f"{key}.levels", "must be a non-empty array of tables ([[factors.X.levels]])")
        return None
    levels = []
    for i, lv in enumerate(levels_raw):
        lkey = f"{key}.levels[{i}]"
        if not isinstance(lv, dict):
            chk.bad(lkey, "must be a table")
            continue
        level = _level(chk, fname, lkey, lv, base, movements)
        if level is not None:
            levels.append(level)
    names = [lv.name for lv in levels]
    for n in sorted({n for n in names if names.count(n) > 1}):
        chk.bad(f"{key}.levels", f"level name {n!r} is used twice")
    baseline = raw.get("baseline", names[0] if names else "")
    if names and baseline not in names:
        chk.bad(f"{key}.baseline", f"{_short(baseline)} is not one of the levels {_short(names)}")
    return Factor(fname, tuple(levels), str(baseline))


def _level(chk: _Checker, fname: str, key: str, lv: dict, base: Path, movements) -> Level | None:
    for k in lv:
        if k not in LEVEL_KEYS[fname]:
            chk.bad(f"{key}.{k}", f"unknown key of a {fname} level (expected one of "
                    f"{', '.join(LEVEL_KEYS[fname])})")
    name = lv.get("name")
    if (not isinstance(name, str) or not name or len(name) > MAX_NAME
            or not all(c.isalnum() or c in "._-+" for c in name)):
        chk.bad(f"{key}.name", f"every level needs a name of 1 ... {MAX_NAME} letters, digits, "
                f"'._-+', got {_short(name)}")
        return None
    s: dict[str, Any] = {}
    if fname == "signal":
        program = lv.get("program", "recorded")
        if program not in PROGRAMS:
            chk.bad(f"{key}.program", f"must be one of {', '.join(PROGRAMS)}, got {_short(program)}")
        s["program"] = program
        if "cycle_scale" in lv:
            s["cycle_scale"] = chk.number(f"{key}.cycle_scale", lv["cycle_scale"], 0.0,
                                          lo_open=True)
        for k in ("split_extra_s", "clearance_extra_s"):
            if k in lv:
                s[k] = _per_movement(chk, f"{key}.{k}", lv[k], movements, k == "clearance_extra_s")
    elif fname == "demand":
        scale = lv.get("scale", {ALL: 1.0})
        if isinstance(scale, int | float) and not isinstance(scale, bool):
            scale = {ALL: scale}
        if not isinstance(scale, dict) or not scale:
            chk.bad(f"{key}.scale", f"must be a number or a table {{ALL|NB|EB|SB|WB = x}}, "
                    f"got {_short(scale)}")
            scale = {}
        out = {}
        for k, v in scale.items():
            if k not in (ALL, *APPROACHES):
                chk.bad(f"{key}.scale.{k}", f"unknown approach (expected ALL, {', '.join(APPROACHES)})")
                continue
            x = chk.number(f"{key}.scale.{k}", v, 0.0, 10.0)
            if x is not None:
                out[k] = x
        s["scale"] = out
        s["shift_max_s"] = chk.number(f"{key}.shift_max_s", lv.get("shift_max_s", DEFAULT_SHIFT_MAX_S),
                                      0.0, 3600.0)
    elif fname == "vtypes":
        source = lv.get("source", "defaults")
        if source not in VTYPE_SOURCES:
            chk.bad(f"{key}.source", f"must be one of {', '.join(VTYPE_SOURCES)}, got {_short(source)}")
        s["source"] = source
        for k in ("file", "calibration_report"):
            if k in lv:
                if not isinstance(lv[k], str) or not lv[k]:
                    chk.bad(f"{key}.{k}", f"must be a file path, got {_short(lv[k])}")
                else:
                    s[k] = (base / lv[k]) if not Path(lv[k]).is_absolute() else Path(lv[k])
        if source == "bootstrap":
            draw = lv.get("draw", 0)
            if isinstance(draw, bool) or not isinstance(draw, int) or draw < 0:
                chk.bad(f"{key}.draw", f"must be an integer >= 0, got {_short(draw)}")
            s["draw"] = draw
        elif "draw" in lv:
            chk.bad(f"{key}.draw", "only a 'bootstrap' level draws parameters")
    elif fname == "av_share":
        s["share"] = chk.number(f"{key}.share", lv.get("share", 0.0), 0.0, 1.0)
        vid = lv.get("vtype_id", "AV")
        if not isinstance(vid, str) or not vid.isidentifier():
            chk.bad(f"{key}.vtype_id", f"must be a vType id (letters, digits, _), got {_short(vid)}")
        s["vtype_id"] = str(vid)
        if "vtype_file" in lv:
            if not isinstance(lv["vtype_file"], str):
                chk.bad(f"{key}.vtype_file", f"must be a file path, got {_short(lv['vtype_file'])}")
            else:
                p = Path(lv["vtype_file"])
                s["vtype_file"] = p if p.is_absolute() else base / p
            if "vtype" in lv:
                chk.bad(f"{key}.vtype", "give either 'vtype' attributes or a 'vtype_file'")
        else:
            attrs = lv.get("vtype", DEFAULT_AV_VTYPE)
            if not isinstance(attrs, dict) or any(not isinstance(k, str) or not k.isidentifier()
                                                  or isinstance(v, bool | dict | list)
                                                  for k, v in attrs.items()):
                chk.bad(f"{key}.vtype", "must be a table of SUMO vType attributes "
                        f"(name = number or string), got {_short(attrs)}")
                attrs = {}
            s["vtype"] = dict(attrs)
    return Level(fname, name, s, key)


def _per_movement(chk: _Checker, key: str, raw: Any, movements, clearance: bool) -> dict | None:
    if not isinstance(raw, dict) or not raw:
        chk.bad(key, f"must be a table {{MOVEMENT = seconds}} (or ALL = seconds), got {_short(raw)}")
        return None
    out = {}
    for m, v in raw.items():
        if m != ALL and movements and m not in movements:
            chk.bad(f"{key}.{m}", f"unknown movement (the site's signal movements: "
                    f"{', '.join(movements)}, or ALL)")
            continue
        x = chk.number(f"{key}.{m}", v, -600.0, 600.0)
        if x is not None:
            out[m] = x
    return out


def _design(chk: _Checker, design: str, runs_raw: Any, factors: dict[str, Factor],
            seeds: list[int]) -> list[RunPoint]:
    combos: list[dict[str, Level]] = []
    if design == "full_factorial":
        if runs_raw is not None:
            chk.bad("runs", "a [[runs]] list needs sweep.design = 'list'")
        total = math.prod(len(factors[f].levels) for f in FACTORS) * len(seeds)
        if total > MAX_RUNS:  # before the product is built: it could be billions of runs
            chk.bad("factors", f"the full factorial design has {total} runs ("
                    + " x ".join(f"{len(factors[f].levels)} {f}" for f in FACTORS)
                    + f" levels x {len(seeds)} seeds), more than {MAX_RUNS}")
            return []
        for picks in product(*(factors[f].levels for f in FACTORS)):
            combos.append(dict(zip(FACTORS, picks, strict=True)))
    else:
        if not isinstance(runs_raw, list) or not runs_raw:
            chk.bad("runs", "design 'list' needs [[runs]] tables naming a level per factor")
            return []
        for i, r in enumerate(runs_raw):
            if not isinstance(r, dict):
                chk.bad(f"runs[{i}]", "must be a table")
                continue
            pick = {}
            for fname in r:
                if fname not in FACTORS:
                    chk.bad(f"runs[{i}].{fname}", f"unknown factor (known: {', '.join(FACTORS)})")
            for fname in FACTORS:
                fac = factors[fname]
                want = r.get(fname, fac.baseline)
                names = [lv.name for lv in fac.levels]
                if want not in names:
                    chk.bad(f"runs[{i}].{fname}",
                            f"{_short(want)} is not a level of {fname} ({_short(names)})")
                    continue
                pick[fname] = fac.level(want)
            if len(pick) == len(FACTORS):
                combos.append(pick)
    if len(combos) * len(seeds) > MAX_RUNS:
        chk.bad("sweep.seeds", f"the design has {len(combos) * len(seeds)} runs, more than "
                f"{MAX_RUNS}")
        return []
    out: list[RunPoint] = []
    for combo in combos:
        for seed in seeds:
            out.append(RunPoint(len(out), combo, seed))
    return out
