"""Replay observed traffic in SUMO through libsumo: exact replay, model-driven injection, hybrid.

Library API (also used by the co-simulation to drive background traffic)::

    from citysim_twin.replay.engine import ReplayEngine
    engine = ReplayEngine(plan, net_file, additional=[tls_file])   # plan: replay_plan.build_plan
    sumo = engine.start()          # starts libsumo (or engine.attach(sumo) to a running one)
    while not engine.done:
        info = engine.step()       # one data step: insert, moveToXY, simulationStep, record
        ...                        # info.step, info.data_time [s], info.sim_time [s]
        sumo.vehicle.getIDList()   # full libsumo access between steps
    result = engine.finish()       # ReplayResult: simulated tracks, per-vehicle table, metrics
    engine.close()

What one :meth:`ReplayEngine.step` does, for data step ``k`` (data time ``k·dt``):

1. vehicles whose first sample is at ``k`` are added with their full matched route and their own
   length and width (model-driven ones at their observed lane, position and speed);
2. every exactly replayed vehicle present at ``k`` is moved with
   ``vehicle.moveToXY(id, edge, lane, x, y, angle, keepRoute)`` — ``x, y`` the front-bumper
   centre (box centre + length/2 along the heading), edge and lane the map-matched hints,
   ``keepRoute=3`` (stay on the route, exact position); in hybrid runs their observed speed is
   passed with ``setPreviousSpeed`` so that model-driven followers react to it;
3. ``simulationStep()``; afterwards SUMO's time is ``k·dt + time_shift``;
4. poses are read through subscriptions; vehicles past their last sample are removed.

Signals: the network's static tlLogic (built from the recorded log) runs on SUMO's clock. SUMO
cannot begin at a negative time, so when the data start at t = 0 the whole run is shifted by one
step (``time_shift = dt``) and every traffic light's current phase is extended by ``dt`` once at
the start, which keeps the signal programme in sync with the data clock.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd

from citysim_twin.geo import Georeference
from citysim_twin.replay.plan import EXACT, MODEL, ReplayPlan
from citysim_twin.sumo import session
from citysim_twin.tracks import SUMO_VCLASS

log = logging.getLogger(__name__)

KEEP_ROUTE = 3
"""moveToXY keepRoute bits: 1 = map onto the route, 2 = exact x/y (see docs/sumo_notes)."""
MODEL_EXTRA_S = 300.0
"""How long [s] model-driven vehicles may keep driving after the last observed step."""
INSERTION_CHECKS = "collision"
"""SUMO insertion checks for model-driven vehicles: observed vehicles really were there, so only
a physical overlap may delay them (SUMO's default safe-gap checks would hold queued vehicles back)."""
INVALID_BELOW = -1e9
"""Subscription values below this are SUMO's INVALID_DOUBLE (vehicle not in the network yet)."""
DISTANCE_TOLERANCE_M = 0.5
"""A model-driven vehicle has covered its observed path when within this distance [m] of it."""


@dataclass(frozen=True)
class StepInfo:
    """What :meth:`ReplayEngine.step` did: data step index, data and SUMO time [s], vehicles."""

    step: int
    data_time: float
    sim_time: float
    vehicles: int


@dataclass
class ReplayResult:
    """Outcome of a run: raw recordings plus counters (metrics: :mod:`.replay_metrics`)."""

    plan: ReplayPlan
    georef: Georeference
    exact_present: np.ndarray  # (rows,) bool per exact pose row
    exact_x: np.ndarray  # SUMO front bumper [m]
    exact_y: np.ndarray
    exact_angle: np.ndarray  # [deg]
    exact_speed: np.ndarray  # [m/s]
    exact_lane: list  # SUMO lane id per row ('' when absent)
    model_rows: pd.DataFrame  # step, vehicle, x, y, angle, speed, lane, lane_pos, distance
    inserted_step: dict[int, int]  # vehicle index → data step it first appeared
    arrived_step: dict[int, int]  # model vehicle index → first data step it was gone again
    lost: set[int]  # vehicle indices missing before their last sample
    teleports: int
    steps_run: int
    wall_seconds: float
    time_shift: float
    signal_states: dict[str, list[str]] = field(default_factory=dict)
    refused: dict[str, str] = field(default_factory=dict)  # vehicle id → SUMO's reason


class ReplayEngine:
    """Stream a :class:`ReplayPlan` into one libsumo simulation, one data step per :meth:`step`."""

    def __init__(
        self,
        plan: ReplayPlan,
        net_file: str | Path,
        georef: Georeference,
        *,
        additional: Sequence[str | Path] = (),
        fcd_file: str | Path | None = None,
        gui: bool = False,
        seed: int = 42,
        keep_route: int = KEEP_ROUTE,
        record_signals: bool = False,
        insertion_checks: str = INSERTION_CHECKS,
        sumo_extra: Sequence[str] = (),
    ):
        self.plan = plan
        self.net_file = Path(net_file)
        self.georef = georef
        self.additional = [Path(a) for a in additional if a]
        self.fcd_file = fcd_file
        self.gui = gui
        self.seed = seed
        self.keep_route = keep_route
        self.record_signals = record_signals
        self.insertion_checks = insertion_checks
        self.sumo_extra = list(sumo_extra)
        self.sumo: ModuleType | None = None
        self._k = 0
        self._own_sim = False
        rows = len(plan.row_step)
        self._present = np.zeros(rows, bool)
        self._x = np.full(rows, np.nan)
        self._y = np.full(rows, np.nan)
        self._angle = np.full(rows, np.nan)
        self._speed = np.full(rows, np.nan)
        self._lane = [""] * rows
        self._model: list[tuple] = []
        self._inserted: dict[int, int] = {}
        self._lost: set[int] = set()
        self._active_exact: dict[int, str] = {}
        self._active_model: dict[int, str] = {}
        self._model_reached: set[int] = set()
        self._arrived: dict[int, int] = {}
        self.failed: dict[str, str] = {}  # vehicle id → why SUMO refused it
        self._teleports = 0
        self._wall = 0.0
        self._signals: dict[str, list[str]] = {}
        # hot-loop lists (plain Python objects are much faster than numpy scalars in libsumo calls)
        vids = [v.vid for v in plan.vehicles]
        lane_ids = plan.lane_ids
        self._row_vid = [vids[i] for i in plan.row_vehicle.tolist()]
        self._row_edge = [lane_ids[k].rsplit("_", 1)[0] for k in plan.row_lane.tolist()]
        self._row_lane_no = [int(lane_ids[k].rsplit("_", 1)[1]) for k in plan.row_lane.tolist()]
        self._row_x = plan.row_x.tolist()
        self._row_y = plan.row_y.tolist()
        self._row_angle = plan.row_angle.tolist()
        self._row_speed = plan.obs.loc[plan.obs["mode"] == EXACT, "speed"].to_numpy().tolist()
        self._starts = plan.step_start.tolist()
        self._by_first: dict[int, list[int]] = {}
        self._by_last: dict[int, list[int]] = {}
        for i, v in enumerate(plan.vehicles):
            self._by_first.setdefault(v.first_step, []).append(i)
            if v.mode == EXACT:
                self._by_last.setdefault(v.last_step, []).append(i)
        self.hybrid = any(v.mode == MODEL for v in plan.vehicles) and any(
            v.mode == EXACT for v in plan.vehicles
        )
        dt = plan.step_length
        begin = plan.data_begin_time - dt
        self.begin_time = max(round(begin, 3), 0.0)
        self.time_shift = round(self.begin_time - begin, 6)

    # ---- lifecycle ------------------------------------------------------------------------
    def sumo_args(self) -> list[str]:
        """SUMO options of this run (net, additional files, step, begin, outputs)."""
        extra = list(self.sumo_extra)
        if self.fcd_file is not None:
            extra += ["--fcd-output", str(self.fcd_file)]
        extra += self.required_sumo_options()
        return session.sumo_args(
            self.net_file,
            additional=self.additional,
            step_length=self.plan.step_length,
            begin=self.begin_time,
            seed=self.seed,
            extra=extra,
        )

    def start(self) -> ModuleType:
        """Start SUMO (libsumo, or sumo-gui through traci when ``gui``); returns the module."""
        sumo = session.start(self.sumo_args(), gui=self.gui)
        self.sumo = sumo
        self._own_sim = True
        self._prepare()
        return sumo

    @property
    def _sim(self) -> ModuleType:
        """The simulation being driven (libsumo or traci); an error before start/attach."""
        if self.sumo is None:
            raise RuntimeError("ReplayEngine: no simulation; call start() or attach() first")
        return self.sumo

    def attach(self, sumo: ModuleType, *, delay_signals: bool = True) -> None:
        """Drive an already running simulation (its step must equal the plan's step).

        Start it at :attr:`begin_time` with :meth:`required_sumo_options`; when that implies a
        time shift the signals are delayed by it, as in :meth:`start`.
        """
        self.sumo = sumo
        dt = sumo.simulation.getDeltaT()
        if abs(dt - self.plan.step_length) > 1e-9:
            raise ValueError(f"running simulation steps {dt} s, the plan needs {self.plan.step_length} s")
        self.time_shift = round(sumo.simulation.getTime() + dt - self.plan.data_begin_time, 6)
        self._prepare(delay_signals=delay_signals)

    def required_sumo_options(self) -> list[str]:
        """SUMO options this plan needs besides net/step/begin (insertion checks of model mode)."""
        if any(v.mode == MODEL for v in self.plan.vehicles) and self.insertion_checks:
            return ["--insertion-checks", self.insertion_checks]
        return []

    def _prepare(self, delay_signals: bool = True) -> None:
        sumo = self._sim
        self._types = set(sumo.vehicletype.getIDList())
        self._type_of_class: dict[str, str] = {}
        for t in sorted(self._types):
            self._type_of_class.setdefault(sumo.vehicletype.getVehicleClass(t), t)
        for v in self.plan.vehicles:
            sumo.route.add(f"route_{v.vid}", v.route)
        enable_lane_hints(sumo, self.plan.lane_ids)
        if delay_signals and self.time_shift > 0:
            shift_signals(sumo, self.time_shift)

    def _vtype_for(self, vclass: str) -> str:
        """vType of a model-driven vehicle: by class name (``car``…), else by SUMO vClass."""
        if vclass in self._types:
            return vclass
        return self._type_of_class.get(SUMO_VCLASS.get(vclass, vclass), "DEFAULT_VEHTYPE")

    @property
    def done(self) -> bool:
        """True when every observed step ran and no model-driven vehicle still needs time."""
        if self._k < self.plan.n_steps:
            return False
        if not self._active_model or len(self._model_reached) >= len(self._active_model):
            return True
        return self._k >= self.plan.n_steps + int(MODEL_EXTRA_S / self.plan.step_length)

    @property
    def data_step(self) -> int:
        """Index of the next data step to run."""
        return self.plan.begin_step + self._k

    # ---- the loop ---------------------------------------------------------------------------
    def step(self) -> StepInfo:
        """Advance one data step (see the module docstring)."""
        t0 = time.perf_counter()
        sumo = self._sim
        veh = sumo.vehicle
        plan = self.plan
        k = self._k
        step = plan.begin_step + k
        for i in self._by_first.get(step, ()):
            self._insert(i)
        if k < plan.n_steps:
            a, b = self._starts[k], self._starts[k + 1]
            vid, edge, lane = self._row_vid, self._row_edge, self._row_lane_no
            xs, ys, ang = self._row_x, self._row_y, self._row_angle
            keep = self.keep_route
            move = veh.moveToXY
            if self.failed:  # rows of vehicles SUMO refused carry no id
                for r in range(a, b):
                    if vid[r] is not None:
                        move(vid[r], edge[r], lane[r], xs[r], ys[r], ang[r], keep)
            else:
                for r in range(a, b):
                    move(vid[r], edge[r], lane[r], xs[r], ys[r], ang[r], keep)
            if self.hybrid:
                sp = self._row_speed
                for r in range(a, b):
                    if vid[r] is not None:
                        veh.setPreviousSpeed(vid[r], sp[r])
        else:
            a = b = 0
        sumo.simulationStep()
        self._teleports += sumo.simulation.getStartingTeleportNumber()
        res = veh.getAllSubscriptionResults()
        self._record_exact(res, a, b, step)
        self._record_model(res, step)
        for i in self._by_last.get(step, ()):
            vid_i = self._active_exact.pop(i, None)
            if vid_i is not None and vid_i in res:
                veh.unsubscribe(vid_i)
                veh.remove(vid_i)
        if self.record_signals:
            for t in sumo.trafficlight.getIDList():
                self._signals.setdefault(t, []).append(sumo.trafficlight.getRedYellowGreenState(t))
        self._k += 1
        self._wall += time.perf_counter() - t0
        return StepInfo(step, step * plan.step_length, sumo.simulation.getTime(), len(res))

    def _insert(self, i: int) -> None:
        v = self.plan.vehicles[i]
        veh = self._sim.vehicle
        c = self._sim.constants
        try:
            if v.mode == EXACT:  # pose-driven: the class must not restrict the lanes it may use
                veh.add(v.vid, f"route_{v.vid}", typeID="DEFAULT_VEHTYPE", depart="now")
                veh.setLaneChangeMode(v.vid, 0)  # SUMO's lane changer must not move it
                variables = [c.VAR_POSITION, c.VAR_ANGLE, c.VAR_LANE_ID, c.VAR_SPEED]
            else:
                vtype = self._vtype_for(v.vclass)
                speed = min(v.depart_speed, self._sim.vehicletype.getMaxSpeed(vtype))
                veh.add(
                    v.vid, f"route_{v.vid}", typeID=vtype, depart="now",
                    departLane=str(v.depart_lane), departPos=f"{v.depart_pos:.3f}",
                    departSpeed=f"{speed:.3f}",
                )
                variables = [c.VAR_POSITION, c.VAR_ANGLE, c.VAR_LANE_ID, c.VAR_SPEED,
                             c.VAR_LANEPOSITION, c.VAR_DISTANCE]
            veh.setLength(v.vid, v.length * self.georef.scale)
            veh.setWidth(v.vid, v.width * self.georef.scale)
            veh.subscribe(v.vid, variables)
        except self._sim.TraCIException as exc:
            log.warning("vehicle %s could not be added to SUMO: %s", v.vid, exc)
            self.failed[v.vid] = str(exc)
            self._lost.add(i)
            for r in np.flatnonzero(self.plan.row_vehicle == i).tolist():
                self._row_vid[r] = None
            return
        (self._active_exact if v.mode == EXACT else self._active_model)[i] = v.vid

    def _record_exact(self, res: dict, a: int, b: int, step: int) -> None:
        c = self._sim.constants
        P, A, L, S = c.VAR_POSITION, c.VAR_ANGLE, c.VAR_LANE_ID, c.VAR_SPEED
        vid = self._row_vid
        vehicle = self.plan.row_vehicle
        for r in range(a, b):
            d = res.get(vid[r])
            if d is None or d[P][0] < INVALID_BELOW:  # unknown, or still waiting for insertion
                self._lost.add(int(vehicle[r]))
                continue
            self._present[r] = True
            self._x[r], self._y[r] = d[P]
            self._angle[r] = d[A]
            self._speed[r] = d[S]
            self._lane[r] = d[L]
            i = int(vehicle[r])
            if i not in self._inserted:
                self._inserted[i] = step

    def _record_model(self, res: dict, step: int) -> None:
        if not self._active_model:
            return
        c = self._sim.constants
        for i, vid in self._active_model.items():
            d = res.get(vid)
            if d is None or d[c.VAR_POSITION][0] < INVALID_BELOW:  # arrived, or not inserted yet
                if i in self._inserted and i not in self._arrived:
                    self._arrived[i] = step
                    self._model_reached.add(i)
                continue
            if i not in self._inserted:
                self._inserted[i] = step
            x, y = d[c.VAR_POSITION]
            dist = d[c.VAR_DISTANCE]
            self._model.append((step, i, x, y, d[c.VAR_ANGLE], d[c.VAR_SPEED], d[c.VAR_LANE_ID],
                                d[c.VAR_LANEPOSITION], dist))
            if dist >= self.plan.vehicles[i].observed_distance_m - DISTANCE_TOLERANCE_M:
                self._model_reached.add(i)

    def run(self, advance: Callable[[int], None] | None = None) -> ReplayResult:
        """Run to the end (``advance(n)`` is called per step, e.g. a progress bar) and finish."""
        while not self.done:
            self.step()
            if advance is not None:
                advance(1)
        return self.finish()

    def finish(self) -> ReplayResult:
        """Collect the recordings (the simulation keeps running until :meth:`close`)."""
        model = pd.DataFrame(
            self._model,
            columns=["step", "vehicle", "x", "y", "angle", "speed", "lane", "lane_pos", "distance"],
        )
        # a model vehicle that never appeared is "lost" only in the sense of never inserted
        return ReplayResult(
            plan=self.plan,
            georef=self.georef,
            exact_present=self._present,
            exact_x=self._x,
            exact_y=self._y,
            exact_angle=self._angle,
            exact_speed=self._speed,
            exact_lane=self._lane,
            model_rows=model,
            inserted_step=dict(self._inserted),
            arrived_step=dict(self._arrived),
            lost=set(self._lost),
            teleports=int(self._teleports),
            steps_run=self._k,
            wall_seconds=self._wall,
            time_shift=self.time_shift,
            signal_states=self._signals,
            refused=dict(self.failed),
        )

    def close(self) -> None:
        """Close the simulation if this engine started it."""
        if self._own_sim and self.sumo is not None:
            session.close(self.sumo)
        self.sumo = None


def enable_lane_hints(sumo, lane_ids) -> None:
    """Make moveToXY's lane hint work on nets that carry ``origId`` lane parameters.

    moveToXY compares ``edge + "_" + lane index`` with each lane's ``origId`` parameter (its id
    when absent); netconvert's ``--output.original-names`` sets ``origId`` to the OSM way id, so
    no hint could ever match. Setting the parameter of the simulation's normal lanes to their
    own id (in memory only; the net file is untouched) restores the hints.
    """
    for lane in lane_ids:
        if lane.startswith(":"):
            continue
        if sumo.lane.getParameter(lane, "origId") not in ("", lane):
            sumo.lane.setParameter(lane, "origId", lane)


def shift_signals(sumo, delay_s: float) -> None:
    """Delay every traffic light's programme by ``delay_s`` [s] (extends the current phase)."""
    now = sumo.simulation.getTime()
    for tl in sumo.trafficlight.getIDList():
        remaining = sumo.trafficlight.getNextSwitch(tl) - now
        sumo.trafficlight.setPhaseDuration(tl, remaining + delay_s)
