"""Client library for the co-simulation server (pure Python + msgpack; no SUMO needed).

    from citysim_twin.cosim import Client
    with Client(port=8815, token=TOKEN) as sim:         # hello / welcome
        state = sim.step([{"id": "ego", "x": 0.0, "y": -20.0, "yaw": 1.57}])
        for v in state["vehicles"]: ...                 # every SUMO vehicle, export frame
    # leaving the block sends bye: the server writes its outputs and ends the run

``TOKEN`` is the run's shared secret: the server logs it at start and writes it to
``<out>/<site>/cosim/token``; without a ``token`` argument the client reads the environment
variable ``CITYSIM_TWIN_COSIM_TOKEN``. ``host`` may be an IPv6 address (``"::1"``).

Poses are box centres in the frame chosen at connect time (``"local"``: the USD/OpenDRIVE
export's local metres, or ``"wgs84"``: lon/lat degrees), yaw [rad] counter-clockwise from east.
"""

from __future__ import annotations

import os
import socket
from collections.abc import Sequence
from typing import Any

from citysim_twin.cosim import protocol as P
from citysim_twin.cosim.access import TOKEN_ENV


class ServerError(Exception):
    """The server answered with an ``error`` message (``code`` as in the protocol)."""

    def __init__(self, code: str, message: str, seq: int | None = None):
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.seq = seq


class Client:
    """One lockstep connection. ``frame``: "local" or "wgs84"; ``layout``: "records" (a map per
    vehicle) or "columns" (a map of arrays, faster for many vehicles); ``encoding``: "plain" or,
    with ``columns``, "packed" (numeric columns arrive as numpy arrays, decoded from one binary
    blob each — the fastest; an older server answers with plain lists); ``timeout`` [s] per
    reply; ``token`` the run's shared secret (default ``$CITYSIM_TWIN_COSIM_TOKEN``; a wrong one
    raises :class:`ServerError` ``unauthorized``, a server busy with another client ``busy``)."""

    spin_s: float = 0.003
    """How long [s] :meth:`receive` polls the socket without sleeping before it blocks: a
    sleeping thread wakes ~0.1 ms late, a lockstep reply comes within milliseconds. This burns
    one core while it waits; set it to 0 on an instance (or the class) to always sleep."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 8815,
        *,
        frame: str = "local",
        layout: str = "records",
        encoding: str = "plain",
        name: str = "citysim-twin client",
        timeout: float = 30.0,
        max_message_bytes: int = 64 * P.DEFAULT_MAX_MESSAGE_BYTES,
        token: str | None = None,
    ):
        self.timeout = timeout
        self.max_message_bytes = max_message_bytes
        family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
        self.sock = socket.socket(family, socket.SOCK_STREAM)
        P.set_buffers(self.sock)
        self.sock.settimeout(timeout)
        try:
            self.sock.connect(address)
        except OSError:
            self.sock.close()
            raise
        self.seq = 0
        self.closed = False
        self.ended = False  # the server sent its final state (--max-steps reached)
        hello: dict[str, Any] = {"type": "hello", "protocol": P.PROTOCOL_VERSION, "client": name,
                                 "frame": frame, "layout": layout}
        if encoding != "plain":  # a revision-1 addition: old clients' hello stays as it was
            hello["encoding"] = encoding
        token = token if token is not None else os.environ.get(TOKEN_ENV)
        if token:
            hello["token"] = token
        self._packed_dtypes: dict[str, str] | None = None
        try:
            self.welcome = self.request(hello)
        except BaseException:  # refused (unauthorized, busy, version...): nothing to say bye to
            self.closed = True
            self.sock.close()
            raise
        if self.welcome.get("encoding") == "packed":
            self._packed_dtypes = dict(self.welcome.get("packed_dtypes") or P.PACKED_DTYPES)

    # ---- raw messaging -------------------------------------------------------------------
    def send(self, message: dict[str, Any]) -> None:
        P.send_message(self.sock, message)

    def receive(self) -> dict[str, Any]:
        reply = P.recv_message(self.sock, max_bytes=self.max_message_bytes, timeout=self.timeout,
                               spin_s=self.spin_s)
        if reply["type"] == "error":
            raise ServerError(reply.get("code", "?"), reply.get("message", ""), reply.get("seq"))
        if self._packed_dtypes is not None and reply["type"] == "state":
            reply["vehicles"] = P.unpack_columns(reply["vehicles"], self._packed_dtypes)
        return reply

    def request(self, message: dict[str, Any]) -> dict[str, Any]:
        """Send one message and return the reply (raises :class:`ServerError` on ``error``)."""
        self.send(message)
        return self.receive()

    # ---- the loop ------------------------------------------------------------------------
    @property
    def step_length(self) -> float:
        """The agreed simulation step [s]."""
        return float(self.welcome["step_length"])

    def step(self, egos: Sequence[dict[str, Any]] | dict[str, Any] = ()) -> dict[str, Any]:
        """Send the egos' poses for the next step; returns the ``state`` after SUMO advanced.

        Each ego: ``id``, ``x``, ``y``, ``yaw`` (required), optional ``z``, ``speed``,
        ``signals`` (SUMO bits, see ``welcome["signal_bits"]``), ``length``, ``width``,
        ``vclass``. An ego left out of a step is removed from SUMO. ``state["final"]`` is true
        on the last step the server accepts (``--max-steps``); then :attr:`ended` is set.
        """
        if self.ended:
            raise ServerError("ended", "the server ended the run after the previous (final) step")
        if isinstance(egos, dict):
            egos = [egos]
        reply = self.request({"type": "step", "seq": self.seq + 1, "egos": list(egos)})
        self.seq += 1
        self.ended = bool(reply.get("final", False))
        return reply

    def close(self) -> dict[str, Any] | None:
        """Say bye (the server writes its outputs) and close; returns the server's summary."""
        if self.closed:
            return None
        self.closed = True
        if self.ended:
            self.sock.close()
            return None
        try:
            return self.request({"type": "bye"})
        except (OSError, P.ConnectionClosed, P.MessageTimeout, ServerError):
            return None
        finally:
            self.sock.close()

    def __enter__(self) -> Client:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def vehicles_by_id(state: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """``state["vehicles"]`` (either layout) keyed by vehicle id."""
    return {v["id"]: v for v in P.vehicle_records(state["vehicles"])}
