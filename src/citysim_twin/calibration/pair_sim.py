"""SUMO-in-the-loop simulation of leader–follower pairs (for car-following calibration).

One persistent libsumo simulation per process (see :mod:`citysim_twin.sumo.session`) runs on a
small generated network of ``n_slots`` parallel, unconnected, straight one-lane edges (built once
with netconvert into the cache). Every pair runs on its own edge, so pairs never interact and many
pairs (or many parameter candidates of one pair) advance together in one ``simulationStep``.

A pair run: the leader is replayed (``setSpeed`` with speedMode 0, so its front bumper follows the
given positions exactly under SUMO's semi-implicit Euler update); the follower starts from the
observed front position and speed (inserted, then placed with ``moveTo`` + ``setPreviousSpeed``,
so the insertion safety checks cannot alter it) and is then driven by its vType's car-following
model. Positions are lane positions [m] of the front bumper along the edge; the caller's axis is
shifted onto the edge and back.

Calibration vTypes are copies of per-model base types whose fixed attributes (noise terms 0,
``sigma`` 0, ``speedDev`` 0, ``delta`` ...) are written into the additional file; only attributes
with a TraCI setter (:data:`SETTABLE`) vary per run.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from citysim_twin.errors import ExternalToolError
from citysim_twin.fileio import atomic_write_text
from citysim_twin.network.netconvert import run_netconvert
from citysim_twin.paths import cache_dir
from citysim_twin.sumo import session

log = logging.getLogger(__name__)

LEADER_TYPE = "pair_leader"
SETTABLE = {
    "accel": "setAccel",
    "decel": "setDecel",
    "tau": "setTau",
    "minGap": "setMinGap",
    "maxSpeed": "setMaxSpeed",
    "emergencyDecel": "setEmergencyDecel",
    "speedFactor": "setSpeedFactor",
}
"""vType attributes that a run may set (libsumo ``vehicletype`` setters)."""
START_MARGIN_M = 10.0
"""free edge length [m] behind the follower's rear bumper at the start"""
END_MARGIN_M = 300.0
"""edge length [m] kept ahead of the leader's last position (no end-of-route effects)"""


@dataclass(frozen=True)
class PairRun:
    """One leader–follower run on one axis [m] (front-bumper positions).

    ``leader_front`` (T,) leader front positions at the steps; ``leader_speed0`` its speed at step
    0 [m/s] (later speeds follow from the positions); lengths [m]; ``follower_front0`` [m] and
    ``follower_speed0`` [m/s] the follower's state at step 0; ``base_type`` one of the simulator's
    base vTypes; ``attrs`` its per-run vType attributes (keys of :data:`SETTABLE`).
    """

    leader_front: np.ndarray
    leader_speed0: float
    leader_length: float
    follower_front0: float
    follower_speed0: float
    follower_length: float
    base_type: str
    attrs: dict[str, float] = field(default_factory=dict)


def _fmt(value: float) -> str:
    return repr(float(value))


def pair_network(n_slots: int, edge_length_m: float) -> Path:
    """The cached network of ``n_slots`` parallel one-lane edges ``e0 … e{n-1}`` (built once)."""
    folder = cache_dir() / "calibration"
    net = folder / f"pairnet-{n_slots}x{int(edge_length_m)}.net.xml"
    if net.is_file():
        return net
    folder.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".pairnet.", dir=folder))
    try:
        nodes = ["<nodes>"]
        edges = ["<edges>"]
        for i in range(n_slots):
            y = 20.0 * i
            nodes.append(f'  <node id="a{i}" x="0" y="{y:g}"/>')
            nodes.append(f'  <node id="b{i}" x="{edge_length_m:g}" y="{y:g}"/>')
            edges.append(f'  <edge id="e{i}" from="a{i}" to="b{i}" numLanes="1" speed="70"/>')
        (tmp / "p.nod.xml").write_text("\n".join(nodes + ["</nodes>\n"]))
        (tmp / "p.edg.xml").write_text("\n".join(edges + ["</edges>\n"]))
        run_netconvert(["-n", "p.nod.xml", "-e", "p.edg.xml", "-o", "p.net.xml",
                        "--no-turnarounds", "true"], cwd=tmp, what="the pair network")
        os.replace(tmp / "p.net.xml", net)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return net


def base_types_xml(base_types: dict[str, tuple[str, dict[str, float]]]) -> str:
    """Additional file: the replayed leader's vType and the calibration base vTypes."""
    lines = [
        "<additional>",
        f'  <vType id="{LEADER_TYPE}" carFollowModel="Krauss" sigma="0" speedDev="0" accel="30" '
        'decel="30" emergencyDecel="30" maxSpeed="70"/>',
    ]
    for type_id, (cf_model, attrs) in sorted(base_types.items()):
        extra = " ".join(f"{k}={quoteattr(f'{v:g}')}" for k, v in sorted(attrs.items()))
        lines.append(f'  <vType id="{type_id}" carFollowModel="{cf_model}" {extra}/>')
    lines.append("</additional>\n")
    return "\n".join(lines)


class PairSimulator:
    """The process's SUMO instance for pair runs (use :func:`get_pair_simulator`)."""

    def __init__(
        self,
        base_types: dict[str, tuple[str, dict[str, float]]],
        *,
        dt: float = 0.1,
        n_slots: int = 64,
        edge_length_m: float = 20000.0,
    ):
        self.key = _config_key(base_types, dt, n_slots, edge_length_m)
        self.dt = float(dt)
        self.n_slots = int(n_slots)
        self.edge_length_m = float(edge_length_m)
        self.base_types = dict(base_types)
        net = self.net_file = pair_network(self.n_slots, self.edge_length_m)
        add = cache_dir() / "calibration" / f"pairtypes-{self.key}.add.xml"
        if not add.is_file():
            atomic_write_text(add, base_types_xml(self.base_types))
        args = session.sumo_args(net, additional=[add], step_length=self.dt, extra=[
            "--collision.check-junctions", "false", "--ignore-route-errors", "true",
            # setters store vType attributes as text with --precision digits: keep them exact
            "--precision", "17",
        ])
        self.sumo = session.start(args)
        real_dt = self.sumo.simulation.getDeltaT()
        if abs(real_dt - self.dt) > 1e-12:
            session.close(self.sumo)
            raise ValueError(
                f"SUMO runs at {real_dt} s per step, not {self.dt} s (SUMO time is in whole "
                "milliseconds): choose a step that is a whole number of milliseconds"
            )
        for i in range(self.n_slots):
            self.sumo.route.add(f"r{i}", [f"e{i}"])
        self._slot_types: dict[tuple[int, str], str] = {}
        self._counter = 0
        self.steps = 0  # simulation steps run (for throughput figures)

    def _slot_type(self, slot: int, base: str) -> str:
        key = (slot, base)
        if key not in self._slot_types:
            type_id = f"s{slot}_{base}"
            self.sumo.vehicletype.copy(base, type_id)
            self._slot_types[key] = type_id
        return self._slot_types[key]

    def run(self, runs: Sequence[PairRun]) -> list[tuple[np.ndarray, np.ndarray]]:
        """Simulate the runs; per run the follower's (front position [m], speed [m/s]) per step."""
        out: list[tuple[np.ndarray, np.ndarray]] = []
        for start in range(0, len(runs), self.n_slots):
            out += self._run_batch(runs[start : start + self.n_slots])
        return out

    def _run_batch(self, runs: Sequence[PairRun]) -> list[tuple[np.ndarray, np.ndarray]]:
        sumo, dt = self.sumo, self.dt
        vehicles: list[tuple[str, str, float, int]] = []  # leader, follower, offset [m], steps
        for slot, r in enumerate(runs):
            offset = START_MARGIN_M + r.follower_length - float(r.follower_front0)
            if offset + float(np.max(r.leader_front)) + END_MARGIN_M > self.edge_length_m:
                raise ValueError(
                    f"pair run of {float(np.ptp(r.leader_front)):.0f} m is longer than the "
                    f"calibration edge ({self.edge_length_m:.0f} m)"
                )
            bad = [k for k in r.attrs if k not in SETTABLE]
            if bad:
                raise ValueError(
                    f"vType attribute(s) {bad} cannot vary per run (fix them in the base type)"
                )
            type_id = self._slot_type(slot, r.base_type)
            for attr, value in r.attrs.items():
                getattr(sumo.vehicletype, SETTABLE[attr])(type_id, float(value))
            self._counter += 1
            lid, fid = f"L{self._counter}", f"F{self._counter}"
            sumo.vehicle.add(lid, f"r{slot}", typeID=LEADER_TYPE, depart="now",
                             departPos=_fmt(offset + r.leader_front[0]),
                             departSpeed=_fmt(r.leader_speed0), departLane="0")
            sumo.vehicle.add(fid, f"r{slot}", typeID=type_id, depart="now", departPos="0",
                             departSpeed="0", departLane="0")
            sumo.vehicle.setSpeedMode(lid, 0)
            sumo.vehicle.setLength(lid, float(r.leader_length))
            sumo.vehicle.setLength(fid, float(r.follower_length))
            vehicles.append((lid, fid, offset, len(r.leader_front)))
        sumo.simulationStep()  # inserts only
        self.steps += 1
        results: list[tuple[np.ndarray, np.ndarray]] = []
        for slot, ((lid, fid, offset, n), r) in enumerate(zip(vehicles, runs)):
            if fid not in sumo.vehicle.getIDList() or lid not in sumo.vehicle.getIDList():
                raise ExternalToolError(f"SUMO did not insert the pair vehicles on edge e{slot}")
            sumo.vehicle.moveTo(fid, f"e{slot}_0", offset + float(r.follower_front0))
            sumo.vehicle.setPreviousSpeed(fid, float(r.follower_speed0))
            x = np.empty(n)
            v = np.empty(n)
            x[0], v[0] = r.follower_front0, r.follower_speed0
            results.append((x, v))
        T = max(n for *_, n in vehicles)
        for k in range(1, T):
            for (lid, fid, _off, n), r in zip(vehicles, runs):
                if k < n:
                    sumo.vehicle.setSpeed(lid, (r.leader_front[k] - r.leader_front[k - 1]) / dt)
                elif k == n:
                    sumo.vehicle.remove(lid)
                    sumo.vehicle.remove(fid)
            sumo.simulationStep()
            self.steps += 1
            for (_lid, fid, offset, n), (x, v) in zip(vehicles, results):
                if k < n:
                    x[k] = sumo.vehicle.getLanePosition(fid) - offset
                    v[k] = sumo.vehicle.getSpeed(fid)
        for lid, fid, _off, n in vehicles:
            if n == T:
                sumo.vehicle.remove(lid)
                sumo.vehicle.remove(fid)
        return results

    def is_current(self) -> bool:
        """True while the process's libsumo still runs this simulator's network (another
        part of the program may have started its own simulation in the meantime)."""
        try:
            return self.sumo.simulation.getOption("net-file") == str(self.net_file)
        except Exception:  # no simulation running
            return False

    def close(self) -> None:
        if self.is_current():
            session.close(self.sumo)


def _config_key(base_types, dt, n_slots, edge_length_m) -> str:
    text = json.dumps([sorted((k, v[0], sorted(v[1].items())) for k, v in base_types.items()),
                       dt, n_slots, edge_length_m])
    return hashlib.sha256(text.encode()).hexdigest()[:16]


_process_sim: dict[str, PairSimulator] = {}


def get_pair_simulator(
    base_types: dict[str, tuple[str, dict[str, float]]], *, dt: float = 0.1, n_slots: int = 64
) -> PairSimulator:
    """The process's persistent :class:`PairSimulator` (restarted only when the config changes)."""
    key = _config_key(base_types, dt, n_slots, 20000.0)
    sim = _process_sim.get("sim")
    if sim is not None and sim.key == key and sim.is_current():
        return sim
    if sim is not None:
        sim.close()
    sim = PairSimulator(base_types, dt=dt, n_slots=n_slots)
    _process_sim["sim"] = sim
    return sim
