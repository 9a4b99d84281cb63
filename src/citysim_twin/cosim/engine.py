"""libsumo side of the co-simulation bridge: one SUMO run stepped in lockstep with a client.

:class:`CosimEngine` starts SUMO (through :mod:`citysim_twin.sumo.session`), lets a background
traffic source (flows, or the replay engine's exact / model / hybrid traffic) act before each
step, inserts and moves the external egos with ``moveToXY`` (keepRoute 2: exact position, mapped
onto the nearest lane, so they are real SUMO vehicles that others react to), advances one step and
reads every vehicle's and traffic light's state straight into numpy columns — with libsumo's
getters, or through subscriptions when a replay background subscribes its own vehicles.

Everything here is in **SUMO net coordinates** with SUMO's conventions (front-bumper centre, angle
= compass bearing); frames, protocol and sockets live in :mod:`citysim_twin.cosim`.
"""

from __future__ import annotations

import logging
from bisect import bisect_left
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain
from operator import itemgetter
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from citysim_twin.errors import CitySimTwinError
from citysim_twin.sumo import session

log = logging.getLogger(__name__)

EGO_TYPE = "cosim_ego"
EGO_KEEP_ROUTE = 2  # moveToXY: exact x/y, free lane choice (see docs/sumo_notes.md)


class EngineError(CitySimTwinError):
    """SUMO refused a co-simulation command; the simulation was not advanced."""


@dataclass(frozen=True)
class EgoCommand:
    """One ego for one step, in SUMO terms: front-bumper centre [m, net], angle [deg, bearing]."""

    id: str
    x: float
    y: float
    angle: float
    length: float = 4.6
    width: float = 1.9
    vclass: str = "passenger"
    signals: int | None = None


class Background(Protocol):
    """A source of background traffic driven alongside the egos."""

    name: str

    def sumo_options(self) -> list[str]:
        """Extra SUMO options (route files, …) for the start command line."""

    def after_start(self, sumo) -> None:
        """Called once SUMO runs (add vehicles, subscribe, …)."""

    def before_step(self, sumo, time_s: float) -> None:
        """Called before every step (replayed vehicles move here)."""

    # optional: ``advance(sumo)`` performs the step itself (the replay engine's step does)


@dataclass
class RouteFileBackground:
    """Background traffic from SUMO route/flow files (SUMO drives it entirely)."""

    route_files: Sequence[Path]
    name: str = "flows"
    synthetic: bool = True  # uniform flows are synthetic demand
    source: str = "fringe-to-fringe flows"

    def sumo_options(self) -> list[str]:
        return ["-r", ",".join(str(p) for p in self.route_files)] if self.route_files else []

    def after_start(self, sumo) -> None:
        return None

    def before_step(self, sumo, time_s: float) -> None:
        return None


@dataclass
class EngineConfig:
    """What to run: network, signal programs, background traffic, clock [s] and seed."""

    net_file: Path
    additional: Sequence[Path] = ()
    background: Background | None = None
    step_length: float = 0.1
    begin: float = 0.0
    seed: int = 42
    fcd_file: Path | None = None
    extra_options: Sequence[str] = ()


VEHICLE_FIELDS = ("id", "type", "vclass", "length", "width", "height", "x", "y", "z", "angle",
                  "speed", "signals", "ego")
"""Order of the values in :attr:`StepState.vehicles` rows (SUMO conventions, see module doc)."""


@dataclass
class VehicleColumns:
    """Every vehicle after one step as columns, sorted by id (SUMO conventions, see module doc).

    ``ids``, ``types``, ``vclasses``: lists of str; ``length, width, height`` [m], ``x, y, z``
    front bumper [m, net], ``angle`` [deg, bearing], ``speed`` [m/s]: float64 arrays;
    ``signals``: int64 bit sets; ``ego``: bool (driven by the client).
    """

    ids: list[str]
    types: list[str]
    vclasses: list[str]
    length: np.ndarray
    width: np.ndarray
    height: np.ndarray
    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    angle: np.ndarray
    speed: np.ndarray
    signals: np.ndarray
    ego: np.ndarray

    def __len__(self) -> int:
        return len(self.ids)

    @classmethod
    def empty(cls) -> VehicleColumns:
        f = np.zeros(0)
        return cls([], [], [], f, f, f, f, f, f, f, f, np.zeros(0, np.int64), np.zeros(0, bool))

    def rows(self) -> list[tuple]:
        """One tuple per vehicle in :data:`VEHICLE_FIELDS` order (Python scalars)."""
        return list(zip(self.ids, self.types, self.vclasses, *(
            getattr(self, name).tolist() for name in VEHICLE_FIELDS[3:])))


@dataclass
class StepState:
    """Every vehicle and traffic light after one step.

    ``columns``: :class:`VehicleColumns` (sorted by id); :attr:`vehicles` gives the same as one
    tuple per vehicle in :data:`VEHICLE_FIELDS` order — front bumper ``x, y, z`` [m, net],
    ``angle`` [deg, bearing], ``speed`` [m/s], ``signals`` (bits), ``length/width/height`` [m],
    ``ego`` (driven by the client). ``tls_states``: (id, state).
    """

    time: float
    columns: VehicleColumns
    tls_states: list[tuple[str, str]] = field(default_factory=list)

    @property
    def vehicles(self) -> list[tuple]:
        """The vehicles as rows (built on demand; the server reads :attr:`columns`)."""
        return self.columns.rows()


class CosimEngine:
    """A SUMO simulation stepped by an external client. One per process (libsumo)."""

    def __init__(self, config: EngineConfig):
        self.config = config
        self.sumo: Any = None  # the libsumo module while running
        self.egos: dict[str, EgoCommand] = {}
        self._static: dict[str, tuple[str, str, float, float, float]] = {}
        self._tls_ids: list[str] = []
        self.steps = 0

    # ---- lifecycle -----------------------------------------------------------------------
    def start(self) -> None:
        cfg = self.config
        extra = list(cfg.extra_options)
        if cfg.background is not None:
            extra += cfg.background.sumo_options()
        if cfg.fcd_file is not None:
            extra += ["--fcd-output", str(cfg.fcd_file), "--fcd-output.signals", "true"]
        args = session.sumo_args(
            cfg.net_file,
            additional=cfg.additional,
            step_length=cfg.step_length,
            begin=cfg.begin,
            seed=cfg.seed,
            extra=extra,
        )
        self.sumo = session.start(args)
        sumo = self.sumo
        sumo.vehicletype.copy("DEFAULT_VEHTYPE", EGO_TYPE)
        sumo.vehicletype.setColor(EGO_TYPE, (255, 40, 40, 255))
        self._tls_ids = sorted(sumo.trafficlight.getIDList())
        if cfg.background is not None:
            cfg.background.after_start(sumo)
        self._subscribe_new(list(sumo.vehicle.getIDList()))
        log.info("co-simulation SUMO started (%d traffic lights)", len(self._tls_ids))

    def close(self) -> None:
        if self.sumo is not None:
            session.close(self.sumo)
            self.sumo = None

    @property
    def time(self) -> float:
        return float(self.sumo.simulation.getTime())

    def net_bounds(self) -> tuple[float, float, float, float]:
        """(x min, y min, x max, y max) of the network [m, SUMO net coordinates]."""
        (x0, y0), (x1, y1) = self.sumo.simulation.getNetBoundary()
        return float(x0), float(y0), float(x1), float(y1)

    def traffic_lights(self) -> list[dict[str, Any]]:
        """Static description of each traffic light: its links by index, with stop-line points."""
        sumo = self.sumo
        out = []
        for tls in self._tls_ids:
            links = []
            for index, group in enumerate(sumo.trafficlight.getControlledLinks(tls)):
                if not group:
                    links.append({"index": index, "from_lane": "", "to_lane": "", "via_lane": ""})
                    continue
                from_lane, to_lane, via = group[0]
                shape = [list(map(float, p)) for p in sumo.lane.getShape(from_lane)]
                links.append(
                    {
                        "index": index,
                        "from_lane": from_lane,
                        "to_lane": to_lane,
                        "via_lane": via,
                        "stop_line_xy": shape[-1],
                        "from_shape": shape,
                        "to_shape": [list(map(float, p)) for p in sumo.lane.getShape(to_lane)],
                    }
                )
            out.append({"id": tls, "links": links})
        return out

    # ---- stepping ------------------------------------------------------------------------
    def step(self, egos: Sequence[EgoCommand]) -> StepState:
        """Apply the egos, advance one step, return the state. On :class:`EngineError` SUMO has
        not advanced."""
        sumo = self.sumo
        wanted = {e.id: e for e in egos}
        new = [e for e in egos if e.id not in self.egos]
        gone = [v for v in self.egos if v not in wanted]
        try:
            # check everything first, so that a refused command leaves SUMO untouched
            present = set()
            if new or gone:
                present = set(sumo.vehicle.getIDList()) | set(sumo.simulation.getPendingVehicles())
            for ego in new:
                if ego.id in present:
                    raise EngineError(f"ego id {ego.id!r} is already a SUMO vehicle")
            edges = [sumo.simulation.convertRoad(e.x, e.y, False, e.vclass)[0] for e in new]
            for vid in gone:
                del self.egos[vid]
                self._static.pop(vid, None)
                if vid in present:
                    if self._subscribed:  # else the next step fails on its subscription
                        sumo.vehicle.unsubscribe(vid)
                    sumo.vehicle.remove(vid)
            for ego, edge in zip(new, edges):
                self._add_ego(ego, edge)
            for ego in egos:
                sumo.vehicle.moveToXY(ego.id, "", -1, ego.x, ego.y, ego.angle, EGO_KEEP_ROUTE)
                if ego.signals is not None:
                    sumo.vehicle.setSignals(ego.id, int(ego.signals))
                self.egos[ego.id] = ego
        except EngineError:
            raise
        except Exception as exc:  # noqa: BLE001 - libsumo.TraCIException and friends
            raise EngineError(f"SUMO refused the ego command: {exc}") from None
        background = self.config.background
        if background is not None:
            background.before_step(sumo, self.time)
        advance = getattr(background, "advance", None)
        if advance is not None:
            advance(sumo)
        else:
            sumo.simulationStep()
        self.steps += 1
        self._subscribe_new(sumo.simulation.getDepartedIDList())
        for vid in sumo.simulation.getArrivedIDList():
            self._static.pop(vid, None)
            if self.egos.pop(vid, None) is not None:  # SUMO ended the ego's route: re-add next step
                log.info("ego %s left SUMO at the end of its route; it is re-inserted", vid)
        return self._read_state()

    def _add_ego(self, ego: EgoCommand, edge: str) -> None:
        sumo = self.sumo
        route = f"{EGO_TYPE}_route_{ego.id}"
        if route not in sumo.route.getIDList():
            sumo.route.add(route, [edge])
        sumo.vehicle.add(ego.id, route, typeID=EGO_TYPE, depart="now", departLane="best")
        sumo.vehicle.setVehicleClass(ego.id, ego.vclass)
        sumo.vehicle.setLength(ego.id, ego.length)
        sumo.vehicle.setWidth(ego.id, ego.width)
        sumo.vehicle.setSpeedMode(ego.id, 0)
        sumo.vehicle.setLaneChangeMode(ego.id, 0)
        log.info("ego %s added on edge %s", ego.id, edge)

    @property
    def _subscribed(self) -> bool:
        """Whether vehicles are read through subscriptions: with a replay background, which
        subscribes its own vehicles and re-subscribes some of them; otherwise the engine reads
        every vehicle with libsumo's getters after the step — the same values, and cheaper than
        having SUMO evaluate one subscription per vehicle inside every step."""
        return hasattr(self.config.background, "advance")

    def _subscribe_new(self, ids: Sequence[str]) -> int:
        """Subscribe vehicles (see :attr:`_subscribed`) and cache their static properties;
        returns how many exist."""
        sumo = self.sumo
        tc = sumo.constants
        variables = [tc.VAR_POSITION3D, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_SIGNALS]
        if hasattr(self.config.background, "advance"):
            # a superset of what the replay engine subscribes: re-subscribing never drops theirs
            variables += [tc.VAR_POSITION, tc.VAR_LANE_ID]
        veh = sumo.vehicle
        subscribe = self._subscribed
        known = 0
        for vid in ids:
            try:
                if subscribe:
                    veh.subscribe(vid, variables)
                self._static[vid] = (veh.getTypeID(vid), veh.getVehicleClass(vid),
                                     float(veh.getLength(vid)), float(veh.getWidth(vid)),
                                     float(veh.getHeight(vid)))
                known += 1
            except sumo.TraCIException:  # removed by the background in the same step
                log.debug("vehicle %s vanished before it could be subscribed", vid)
        return known

    def _read_state(self) -> StepState:
        """Every vehicle's state as columns (no per-vehicle objects built here)."""
        if not self._subscribed:
            return self._read_state_getters()
        sumo = self.sumo
        tc = sumo.constants
        pos3d, sig = tc.VAR_POSITION3D, tc.VAR_SIGNALS
        results = sumo.vehicle.getAllSubscriptionResults()
        static = self._static
        ids = sorted(results)
        if not results.keys() <= static.keys():
            ids = self._adopt(ids, results)
        records = list(map(results.__getitem__, ids))
        get_state = sumo.trafficlight.getRedYellowGreenState
        tls_states = [(tls, get_state(tls)) for tls in self._tls_ids]
        n = len(ids)
        try:
            positions = list(map(itemgetter(pos3d), records))
            xyz = np.fromiter(chain.from_iterable(positions), float, 3 * n).reshape(n, 3)
            angle, speed = (np.fromiter(map(itemgetter(var), records), float, n)
                            for var in (tc.VAR_ANGLE, tc.VAR_SPEED))
            signals = np.fromiter(map(itemgetter(sig), records), np.int64, n)
        except (KeyError, ValueError):  # a vehicle the replay engine subscribed differently
            return self._read_state_mixed(ids, records, tls_states)
        return StepState(self.time, self._columns(ids, xyz, angle, speed, signals), tls_states)

    def _read_state_getters(self) -> StepState:
        """:meth:`_read_state` without subscriptions: libsumo's getters, straight into arrays."""
        sumo = self.sumo
        veh = sumo.vehicle
        ids = sorted(veh.getIDList())
        missing = [vid for vid in ids if vid not in self._static]
        if missing:  # present at start, or inserted by a background we do not know: adopt
            self._subscribe_new(missing)
            ids = [vid for vid in ids if vid in self._static]
        get_state = sumo.trafficlight.getRedYellowGreenState
        tls_states = [(tls, get_state(tls)) for tls in self._tls_ids]
        n = len(ids)
        xyz = np.fromiter(chain.from_iterable(map(veh.getPosition3D, ids)), float, 3 * n)
        columns = self._columns(
            ids, xyz.reshape(n, 3), np.fromiter(map(veh.getAngle, ids), float, n),
            np.fromiter(map(veh.getSpeed, ids), float, n),
            np.fromiter(map(veh.getSignals, ids), np.int64, n))
        return StepState(self.time, columns, tls_states)

    def _read_state_mixed(self, ids: list[str], records: list[dict],
                          tls_states: list[tuple[str, str]]) -> StepState:
        """As :meth:`_read_state`, for steps where the hybrid replay subscribed some vehicles
        itself: those without our variables yet are skipped, 2D positions get z = 0."""
        tc = self.sumo.constants
        pos3d, sig = tc.VAR_POSITION3D, tc.VAR_SIGNALS
        keep = [k for k, r in enumerate(records) if pos3d in r and sig in r]
        ids, records = [ids[k] for k in keep], [records[k] for k in keep]
        if not ids:
            return StepState(self.time, VehicleColumns.empty(), tls_states)
        positions = [r[pos3d] for r in records]
        xyz = np.array([(*p[:2], p[2] if len(p) > 2 else 0.0) for p in positions], float)
        angle = np.array([r[tc.VAR_ANGLE] for r in records], float)
        speed = np.array([r[tc.VAR_SPEED] for r in records], float)
        signals = np.array([r[sig] for r in records], np.int64)
        return StepState(self.time, self._columns(ids, xyz, angle, speed, signals), tls_states)

    def _columns(self, ids: list[str], xyz: np.ndarray, angle: np.ndarray, speed: np.ndarray,
                 signals: np.ndarray) -> VehicleColumns:
        """Dynamic arrays + the cached static properties → :class:`VehicleColumns`."""
        if not ids:
            return VehicleColumns.empty()
        n = len(ids)
        static = list(map(self._static.__getitem__, ids))
        types = list(map(itemgetter(0), static))
        vclasses = list(map(itemgetter(1), static))
        size = np.fromiter(chain.from_iterable(map(itemgetter(2, 3, 4), static)), float, 3 * n)
        size = size.reshape(n, 3)
        ego = np.zeros(n, bool)
        for vid, e in self.egos.items():  # setLength made a private type copy: report the
            k = bisect_left(ids, vid)     # ego's own type and size
            if k < n and ids[k] == vid:
                ego[k] = True
                types[k], size[k, 0], size[k, 1] = EGO_TYPE, e.length, e.width
        return VehicleColumns(ids, types, vclasses, size[:, 0], size[:, 1], size[:, 2],
                              xyz[:, 0], xyz[:, 1], xyz[:, 2], angle, speed, signals, ego)

    def _adopt(self, ids: list[str], results: dict) -> list[str]:
        """Subscribe vehicles the replay engine subscribed (or drop those it already removed);
        ``results`` is updated in place. Returns the ids that remain."""
        kept = []
        for vid in ids:
            if vid not in self._static:
                if not self._subscribe_new([vid]):
                    continue
                results[vid] = self.sumo.vehicle.getSubscriptionResults(vid) or results[vid]
            kept.append(vid)
        return kept
