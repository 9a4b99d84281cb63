"""The co-simulation server: one client, lockstep, over a loopback TCP socket.

:class:`CosimServer` owns the socket and the protocol state machine (hello → step* → bye). It
drives an *engine* (duck-typed; :class:`citysim_twin.cosim.engine.CosimEngine` in practice)
that speaks SUMO net coordinates, and converts poses to and from the client's frame with
:class:`~citysim_twin.cosim.frame.CosimFrame`. A bad message gets an ``error`` reply and changes
nothing (the step counter only advances on a successful step), so the client can retry. The run
ends when the client says ``bye``, disconnects, stays silent longer than the step timeout, or
breaks the framing beyond repair; in every case the recorder writes the outputs.
"""

from __future__ import annotations

import gc
import logging
import socket
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from citysim_twin import __version__
from citysim_twin.cosim import protocol as P
from citysim_twin.cosim.engine import EgoCommand, EngineError, StepState
from citysim_twin.cosim.frame import CosimFrame
from citysim_twin.cosim.recorder import CosimRecorder

log = logging.getLogger(__name__)

END_BYE = "client_bye"
END_DISCONNECT = "client_disconnected"
END_TIMEOUT = "step_timeout"
END_PROTOCOL = "protocol_error"
END_NO_CLIENT = "no_client"
END_SIMULATION = "simulation_ended"
END_INTERRUPTED = "interrupted"
END_ERROR = "server_error"
STATE_FIELDS = ("id", "type", "vclass", "length", "width", "height", "x", "y", "z", "yaw",
                "speed", "signals", "ego")
"""Keys of one vehicle in a ``state`` message (box centre, client frame; see the spec)."""
E_INTERNAL = "internal"


@dataclass(frozen=True)
class ServerOptions:
    """Socket and reliability settings. ``host`` defaults to loopback; times in seconds."""

    host: str = "127.0.0.1"
    port: int = 0
    max_message_bytes: int = P.DEFAULT_MAX_MESSAGE_BYTES
    step_timeout_s: float = 30.0
    accept_timeout_s: float | None = 3600.0
    max_steps: int | None = None


class CosimServer:
    """Serve one client in lockstep with ``engine`` (already started)."""

    def __init__(
        self,
        engine,
        frame: CosimFrame,
        recorder: CosimRecorder,
        options: ServerOptions | None = None,
        *,
        info: dict | None = None,
    ):
        self.engine = engine
        self.frame = frame
        self.recorder = recorder
        self.options = options or ServerOptions()
        self.info = dict(info or {})
        self._listener: socket.socket | None = None
        self._ego_sizes: dict[str, tuple[float, float]] = {}

    # ---- socket ----------------------------------------------------------------------------
    def bind(self) -> tuple[str, int]:
        """Bind and listen; returns the (host, port) actually bound (port 0 → ephemeral)."""
        listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        P.set_buffers(listener)  # inherited by the accepted connection
        listener.bind((self.options.host, self.options.port))
        listener.listen(1)
        self._listener = listener
        host, port = listener.getsockname()[:2]
        return host, port

    def serve(self) -> str:
        """Accept one client and run until the end; returns the end reason (outputs written)."""
        if self._listener is None:
            self.bind()
        listener = self._listener
        assert listener is not None  # bind() set it
        listener.settimeout(self.options.accept_timeout_s)
        # Everything allocated so far (modules, network, SUMO start-up) lives for the whole run:
        # keep it out of the cyclic garbage collector's scans, which would otherwise walk it
        # again and again during the lockstep loop (≈ 5 % of the server's time per step).
        gc.freeze()
        reason = END_NO_CLIENT
        try:
            try:
                conn, peer = listener.accept()
            except TimeoutError:
                log.warning("no client connected within %s s", self.options.accept_timeout_s)
                return reason
            finally:
                listener.close()  # one client per run: refuse everybody else
                self._listener = None
            log.info("client connected from %s:%s", *peer[:2])
            with conn:
                conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                reason = self._session(conn)
        except KeyboardInterrupt:
            reason = END_INTERRUPTED
            raise
        finally:
            self.recorder.finish(reason)
        return reason

    # ---- protocol state machine ------------------------------------------------------------
    def _reply_error(self, conn, code: str, message: str, seq=None) -> None:
        self.recorder.error(code)
        log.warning("protocol error %s: %s", code, message)
        try:
            P.send_message(conn, P.error_message(code, message, seq))
        except OSError:
            pass

    def _session(self, conn: socket.socket) -> str:
        opts = self.options
        hello = None
        expected = 1
        while True:
            try:
                msg = P.recv_message(conn, max_bytes=opts.max_message_bytes, timeout=opts.step_timeout_s)
            except P.ConnectionClosed as exc:
                log.info("client gone: %s", exc)
                return END_DISCONNECT
            except P.MessageTimeout as exc:
                self._reply_error(conn, P.E_TIMEOUT, f"{exc} ({opts.step_timeout_s} s); run ended")
                return END_TIMEOUT
            except P.ProtocolError as exc:
                self._reply_error(conn, exc.code, exc.message)
                if exc.fatal:
                    return END_PROTOCOL
                continue
            kind = msg["type"]
            try:
                if kind == "hello":
                    if hello is not None:
                        raise P.ProtocolError(P.E_NOT_READY, "hello was already received")
                    hello = P.parse_hello(msg)
                    self.recorder.client = hello["client"]
                    self.recorder.client_frame = hello["frame"]
                    P.send_message(conn, self._welcome(hello))
                elif kind == "step":
                    wall0, cpu0 = time.perf_counter(), time.thread_time()
                    if hello is None:
                        raise P.ProtocolError(P.E_NOT_READY, "send hello before the first step")
                    poses = P.parse_step(msg, expected, hello["frame"])
                    reply = self._step(expected, poses, hello)
                    final = opts.max_steps is not None and expected >= opts.max_steps
                    reply["final"] = final
                    expected += 1
                    try:
                        P.send_message(conn, reply)
                        self.recorder.timing(time.perf_counter() - wall0,
                                             time.thread_time() - cpu0)
                    finally:  # recorded once the reply is out: the client need not wait for it
                        self.recorder.step(reply["seq"], reply["time"], poses, reply)
                    if final:  # the client was told; no more steps are accepted
                        return END_SIMULATION
                elif kind == "bye":
                    summary = self.recorder.finish(END_BYE)
                    P.send_message(conn, {"type": "bye", "steps": expected - 1, **summary})
                    return END_BYE
                else:
                    raise P.ProtocolError(P.E_UNKNOWN_TYPE, f"unknown message type {kind!r}")
            except P.ProtocolError as exc:
                self._reply_error(conn, exc.code, exc.message, msg.get("seq"))
            except OSError as exc:
                log.info("client gone while replying: %s", exc)
                return END_DISCONNECT
            except Exception as exc:  # a bug or a SUMO failure: end cleanly, keep the outputs
                log.exception("co-simulation step failed")
                self._reply_error(conn, P.E_INTERNAL, f"server error, run ended: {exc}")
                return END_ERROR

    def _welcome(self, hello: dict) -> dict:
        frame = self.frame
        lights = []
        for tls in self.engine.traffic_lights():
            links = []
            for link in tls["links"]:
                link = dict(link)
                for key in ("stop_line_xy", "from_shape", "to_shape"):
                    if key in link:
                        pts = np.asarray(link[key], float).reshape(-1, 2)
                        x, y = frame.sumo_to_frame(pts[:, 0], pts[:, 1], hello["frame"])
                        xy = np.c_[np.asarray(x), np.asarray(y)].tolist()
                        link[key] = xy[0] if key == "stop_line_xy" else xy
                links.append(link)
            lights.append({"id": tls["id"], "links": links})
        additions: dict[str, Any] = {}
        if hello.get("encoding", "plain") != "plain":  # asked for a revision-1 addition
            additions = {"protocol_revision": P.PROTOCOL_REVISION, "encoding": hello["encoding"],
                         "packed_dtypes": dict(P.PACKED_DTYPES)}
        return {
            "type": "welcome",
            "protocol": P.PROTOCOL_VERSION,
            "protocol_name": P.PROTOCOL_NAME,
            "server": f"citysim-twin {__version__}",
            "step_length": float(self.engine.config.step_length),
            "time": self.engine.time,
            "next_seq": 1,
            "frame": frame.describe() | {"client_frame": hello["frame"]},
            "max_message_bytes": self.options.max_message_bytes,
            "step_timeout_s": self.options.step_timeout_s,
            "signal_bits": P.SIGNAL_BITS,
            "traffic_lights": lights,
            **self.info,
            **additions,
        }

    def _step(self, seq: int, poses: list[P.EgoPose], hello: dict) -> dict:
        frame_name = hello["frame"]
        commands = ego_commands(self.frame, poses, frame_name, self._ego_sizes)
        try:
            state = self.engine.step(commands)
        except EngineError as exc:
            raise P.ProtocolError(P.E_SIMULATION, str(exc)) from None
        for pose in poses:
            self._ego_sizes.setdefault(pose.id, (pose.length, pose.width))
        return self._state_message(seq, state, frame_name, hello["layout"],
                                   hello.get("encoding", "plain"))

    def _state_message(self, seq: int, st: StepState, frame_name: str, layout: str = "records",
                       encoding: str = "plain") -> dict:
        """The ``state`` reply: every vehicle in the client's frame (box centre, yaw) and layout.

        ``packed`` (columns layout only) leaves the numeric columns as numpy arrays of
        :data:`~citysim_twin.cosim.protocol.PACKED_DTYPES`; :func:`protocol.encode` sends each
        as one ``bin``. The other layouts carry Python scalars (their bytes are unchanged)."""
        frame = self.frame
        vehicles: list[dict[str, Any]] | dict[str, Any]
        cols = st.columns
        if len(cols):
            yaw = frame.angle_to_yaw(cols.angle)
            cx, cy = frame.front_to_centre(cols.x, cols.y, yaw, cols.length)
            fx, fy = frame.sumo_to_frame(cx, cy, frame_name)
            numeric = (cols.length, cols.width, cols.height, fx, fy, cols.z, yaw, cols.speed,
                       cols.signals, cols.ego)
            if encoding == "packed":
                vehicles = P.pack_columns(dict(zip(STATE_FIELDS, (
                    cols.ids, cols.types, cols.vclasses, *numeric))))
            else:
                lengths, widths, heights, fx, fy, z, yaw, speed, signals, ego = (
                    np.asarray(a).tolist() for a in numeric)
                ids, types, vcls = cols.ids, cols.types, cols.vclasses
                if layout == "columns":
                    vehicles = dict(zip(STATE_FIELDS, (
                        ids, types, vcls, lengths, widths, heights, fx, fy, z, yaw, speed, signals,
                        ego)))
                else:  # a dict literal per vehicle (twice as fast as dict(zip(...)))
                    vehicles = [
                        {"id": i, "type": t, "vclass": c, "length": ln, "width": w, "height": h,
                         "x": xx, "y": yy, "z": zz, "yaw": a, "speed": v, "signals": sg, "ego": e}
                        for i, t, c, ln, w, h, xx, yy, zz, a, v, sg, e in zip(
                            ids, types, vcls, lengths, widths, heights, fx, fy, z, yaw, speed,
                            signals, ego)
                    ]
        elif layout == "columns":
            vehicles = {k: [] for k in STATE_FIELDS}
            if encoding == "packed":
                vehicles = P.pack_columns(vehicles)
        else:
            vehicles = []
        return {
            "type": "state",
            "seq": seq,
            "time": st.time,
            "vehicles": vehicles,
            "traffic_lights": [{"id": tls, "state": s} for tls, s in st.tls_states],
        }


def ego_commands(frame: CosimFrame, poses: list[P.EgoPose], frame_name: str, sizes: dict) -> list:
    """Client poses (box centre, frame) → engine commands (front bumper, SUMO net, bearing).

    ``sizes`` maps ego id → (length, width) fixed at first appearance [m].
    """
    commands = []
    for pose in poses:
        length, width = sizes.get(pose.id, (pose.length, pose.width))
        sx, sy = frame.frame_to_sumo(pose.x, pose.y, frame_name)
        fx, fy = frame.centre_to_front(float(sx), float(sy), pose.yaw, length)
        commands.append(
            EgoCommand(
                id=pose.id, x=float(fx), y=float(fy), angle=frame.yaw_to_angle(pose.yaw),
                length=length, width=width, vclass=pose.vclass, signals=pose.signals,
            )
        )
    return commands
