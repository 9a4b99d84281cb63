"""The co-simulation server: one client, lockstep, over a loopback TCP socket.

:class:`CosimServer` owns the socket and the protocol state machine (hello → step* → bye).
Access: the first connection whose ``hello`` carries the run's token
(:mod:`citysim_twin.cosim.access`) becomes the client; a connection that leaves, breaks the
framing or sends a hello without the token before that is answered (``unauthorized`` for the
token), closed and forgotten: the run goes on waiting. While the client is connected, any other
connection gets the ``busy`` error and is closed (a background thread answers them). Ego poses
outside the network's bounds (+ :data:`POSE_MARGIN_M`) or jumping farther than
:data:`MAX_EGO_SPEED_MPS` × step + :data:`JUMP_SLACK_M` since the previous step are refused with
``invalid`` (nothing changes). It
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
import math
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from citysim_twin import __version__
from citysim_twin.cosim import protocol as P
from citysim_twin.cosim.access import bind_address, new_token, token_matches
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
POSE_MARGIN_M = 500.0
"""How far [m] outside the network's bounding box an ego pose may be (SUMO net coordinates)."""
MAX_EGO_SPEED_MPS = 100.0
"""Fastest plausible ego [m/s]: a pose farther than this × step + :data:`JUMP_SLACK_M` from the
ego's previous one is refused (a teleport, not a drive)."""
JUMP_SLACK_M = 50.0
"""Allowance [m] on top of :data:`MAX_EGO_SPEED_MPS` × step (a client re-placing its ego)."""
BUSY_POLL_S = 0.2
"""How often [s] the busy-answering thread checks that the run is still on."""


@dataclass(frozen=True)
class ServerOptions:
    """Socket and reliability settings. ``host`` defaults to loopback; times in seconds;
    ``token`` the shared secret a client's ``hello`` must carry (None: a new random one, see
    :attr:`CosimServer.token`)."""

    host: str = "127.0.0.1"
    port: int = 0
    max_message_bytes: int = P.DEFAULT_MAX_MESSAGE_BYTES
    step_timeout_s: float = 30.0
    accept_timeout_s: float | None = 3600.0
    max_steps: int | None = None
    token: str | None = None


class _BusyRefuser(threading.Thread):
    """Answers every connection made while the client is connected with ``busy`` and closes it."""

    def __init__(self, listener: socket.socket):
        super().__init__(name="cosim-busy", daemon=True)
        self.listener = listener
        self.stopped = threading.Event()

    def run(self) -> None:
        self.listener.settimeout(BUSY_POLL_S)
        while not self.stopped.is_set():
            try:
                conn, peer = self.listener.accept()
            except TimeoutError:
                continue
            except OSError:  # the listener was closed: the run is over
                return
            with conn:
                log.warning("refused a connection from %s while the client is connected", peer[0])
                try:
                    conn.settimeout(1.0)
                    P.send_message(conn, P.error_message(
                        P.E_BUSY, "another client is connected to this run; connection closed"))
                except OSError:
                    pass

    def stop(self) -> None:
        self.stopped.set()
        self.join(timeout=5 * BUSY_POLL_S)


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
        self.token = self.options.token or new_token()
        """The shared secret a ``hello`` must carry."""
        self._bounds: tuple[float, float, float, float] | None = None

    # ---- socket ----------------------------------------------------------------------------
    def bind(self) -> tuple[str, int]:
        """Bind and listen; returns the (host, port) actually bound (port 0 → ephemeral).
        IPv6 literals (``::1``) bind an IPv6 socket."""
        family, address = bind_address(self.options.host, self.options.port)
        listener = socket.socket(family, socket.SOCK_STREAM)
        try:
            listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            P.set_buffers(listener)  # inherited by the accepted connection
            listener.bind(address)
            listener.listen(8)
        except OSError:
            listener.close()
            raise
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
            client = self._accept_client(listener)
            if client is None:
                log.warning("no client connected within %s s", self.options.accept_timeout_s)
                return reason
            conn, hello = client
            refuser = _BusyRefuser(listener)
            refuser.start()
            try:
                with conn:
                    reason = self._session(conn, hello)
            finally:
                refuser.stop()
        except KeyboardInterrupt:
            reason = END_INTERRUPTED
            raise
        finally:
            listener.close()  # one client per run
            self._listener = None
            self.recorder.finish(reason)
        return reason

    def _accept_client(self, listener: socket.socket) -> tuple[socket.socket, dict] | None:
        """Accept connections until one says hello with the token (welcome sent); returns it
        and its hello, or None when nobody did within the accept timeout."""
        timeout = self.options.accept_timeout_s
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                return None
            listener.settimeout(left)
            try:
                conn, peer = listener.accept()
            except TimeoutError:
                return None
            log.info("connection from %s:%s", *peer[:2])
            conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            try:
                hello = self._greet(conn)
            except OSError as exc:
                log.info("connection from %s lost before hello: %s", peer[0], exc)
                hello = None
            if hello is not None:
                log.info("client %r connected from %s:%s", hello["client"], *peer[:2])
                return conn, hello
            conn.close()

    # ---- protocol state machine ------------------------------------------------------------
    def _reply_error(self, conn, code: str, message: str, seq=None, *, record: bool = True) -> None:
        if record:
            self.recorder.error(code)
        log.warning("protocol error %s: %s", code, message)
        try:
            P.send_message(conn, P.error_message(code, message, seq))
        except OSError:
            pass

    def _greet(self, conn: socket.socket) -> dict | None:
        """Read a new connection's messages until a hello with the token (then record it and
        send the welcome; returns the parsed hello). Other messages get their error reply, as in
        a session; the connection is given up (None; nothing recorded) on a wrong or missing
        token, a framing error beyond repair, silence for the step timeout or a disconnect."""
        opts = self.options
        deadline = time.monotonic() + opts.step_timeout_s
        errors: list[str] = []  # recorded only if this connection becomes the client
        while True:
            left = deadline - time.monotonic()
            try:
                if left <= 0:
                    raise P.MessageTimeout("no hello with the token")
                msg = P.recv_message(conn, max_bytes=opts.max_message_bytes, timeout=left)
            except P.ConnectionClosed:
                return None
            except P.MessageTimeout as exc:
                self._reply_error(conn, P.E_TIMEOUT, f"{exc} ({opts.step_timeout_s} s); "
                                  "connection closed", record=False)
                return None
            except P.ProtocolError as exc:
                self._reply_error(conn, exc.code, exc.message, record=False)
                if exc.fatal:
                    return None
                errors.append(exc.code)
                continue
            try:
                if msg["type"] != "hello":
                    raise P.ProtocolError(P.E_NOT_READY, "send hello before the first step")
                hello = P.parse_hello(msg)
            except P.ProtocolError as exc:
                self._reply_error(conn, exc.code, exc.message, msg.get("seq"), record=False)
                errors.append(exc.code)
                continue
            if not token_matches(msg.get("token"), self.token):
                self._reply_error(conn, P.E_UNAUTHORIZED, "hello without this run's 'token'; "
                                  "connection closed", record=False)
                return None
            for code in errors:
                self.recorder.error(code)
            self.recorder.client = hello["client"]
            self.recorder.client_frame = hello["frame"]
            P.send_message(conn, self._welcome(hello))
            return hello

    def _session(self, conn: socket.socket, hello: dict) -> str:
        """Serve the authenticated client (its ``hello`` already answered) until the end."""
        opts = self.options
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
                    raise P.ProtocolError(P.E_NOT_READY, "hello was already received")
                if kind == "step":
                    wall0, cpu0 = time.perf_counter(), time.thread_time()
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
        self._check_plausible(commands)
        try:
            state = self.engine.step(commands)
        except EngineError as exc:
            raise P.ProtocolError(P.E_SIMULATION, str(exc)) from None
        for pose in poses:
            self._ego_sizes.setdefault(pose.id, (pose.length, pose.width))
        return self._state_message(seq, state, frame_name, hello["layout"],
                                   hello.get("encoding", "plain"))

    def _check_plausible(self, commands: list[EgoCommand]) -> None:
        """Refuse (``invalid``) a pose outside the network's bounds + :data:`POSE_MARGIN_M`, or
        one farther from the ego's previous pose than :data:`MAX_EGO_SPEED_MPS` × step +
        :data:`JUMP_SLACK_M` (SUMO net coordinates, front bumper)."""
        if self._bounds is None:
            self._bounds = self.engine.net_bounds()
        x0, y0, x1, y1 = self._bounds
        m = POSE_MARGIN_M
        max_jump = MAX_EGO_SPEED_MPS * float(self.engine.config.step_length) + JUMP_SLACK_M
        for cmd in commands:
            if not (x0 - m <= cmd.x <= x1 + m and y0 - m <= cmd.y <= y1 + m):
                raise P.ProtocolError(
                    P.E_INVALID, f"ego {cmd.id!r}: pose is more than {m:g} m outside the "
                    "network's bounds")
            previous = self.engine.egos.get(cmd.id)
            if previous is not None:
                jump = math.hypot(cmd.x - previous.x, cmd.y - previous.y)
                if jump > max_jump:
                    raise P.ProtocolError(
                        P.E_INVALID, f"ego {cmd.id!r} moved {jump:.1f} m in one step (at most "
                        f"{max_jump:g} m: {MAX_EGO_SPEED_MPS:g} m/s × step + {JUMP_SLACK_M:g} m)")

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


def ego_commands(frame: CosimFrame, poses: list[P.EgoPose], frame_name: str,
                 sizes: dict) -> list[EgoCommand]:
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
