"""Co-simulation wire protocol (version 1, revision 1): framing, encoding, message validation. No SUMO here.

Every message is a 4-byte unsigned big-endian payload length followed by that many bytes of one
MessagePack map (``msgpack``, UTF-8 strings, no extension types). Each map has a ``"type"`` key.
Payloads larger than the negotiated ``max_message_bytes`` are rejected (and skipped, so the
stream stays in sync). The full specification is ``docs/cosim_protocol.md``; this module is its
executable form, shared by the server and :class:`citysim_twin.cosim.Client`.
"""

from __future__ import annotations

import math
import socket
import struct
import time
from dataclasses import dataclass
from typing import Any

import msgpack
import numpy as np

PROTOCOL_NAME = "citysim-twin-cosim"
PROTOCOL_VERSION = 1
HEADER = struct.Struct("!I")
DEFAULT_MAX_MESSAGE_BYTES = 1 << 20
"""Default bound on one payload [bytes] (1 MiB: ~5,000 vehicles of state)."""
HARD_MAX_DISCARD_BYTES = 1 << 28
"""A declared length above this is treated as garbage: the connection is closed."""
FRAMES = ("local", "wgs84")
LAYOUTS = ("records", "columns")
"""``state.vehicles`` as a list of maps (default) or as one map of equal-length arrays."""
ENCODINGS = ("plain", "packed")
"""How the ``columns`` layout's numeric arrays travel: MessagePack arrays (``plain``, default) or
one MessagePack ``bin`` of little-endian values per column (``packed``, revision 1)."""
PROTOCOL_REVISION = 1
"""Backward-compatible additions to version 1: revision 1 adds the ``packed`` encoding. A server
reports its revision in ``welcome`` only to a client that asked for an addition, so the
messages of every other client are byte for byte those of revision 0."""
PACKED_DTYPES = {
    "length": "<f8", "width": "<f8", "height": "<f8", "x": "<f8", "y": "<f8", "z": "<f8",
    "yaw": "<f8", "speed": "<f8", "signals": "<i4", "ego": "|u1",
}
"""numpy dtype strings of the packed columns (the others — ``id``, ``type``, ``vclass`` — stay
MessagePack arrays of strings). float64 keeps the values identical to the plain layouts'."""

# error codes (the ``code`` of an ``error`` message)
E_MALFORMED = "malformed"  # payload is not a MessagePack map with a string "type"
E_TOO_LARGE = "too_large"  # payload longer than max_message_bytes (skipped)
E_INVALID = "invalid"  # a field is missing, of the wrong type or out of range
E_UNKNOWN_TYPE = "unknown_type"
E_NOT_READY = "not_ready"  # step before hello, or a second hello
E_VERSION = "version"  # the client speaks another protocol version
E_OUT_OF_ORDER = "out_of_order"  # step seq is not the expected one
E_SIMULATION = "simulation"  # SUMO refused the command; nothing was advanced
E_TIMEOUT = "timeout"  # the client was silent longer than the step timeout; the run ended
E_INTERNAL = "internal"  # a server-side failure; the run ended with its outputs written
E_UNAUTHORIZED = "unauthorized"  # hello without the run's token; the connection is closed
E_BUSY = "busy"  # another client is connected; this connection is closed, that run goes on

# SUMO's vehicle signal bits (TraCI VAR_SIGNALS), named for clients
SIGNAL_BITS = {
    "blinker_right": 1 << 0,
    "blinker_left": 1 << 1,
    "blinker_emergency": 1 << 2,
    "brakelight": 1 << 3,
    "frontlight": 1 << 4,
    "foglight": 1 << 5,
    "highbeam": 1 << 6,
    "backdrive": 1 << 7,
    "wiper": 1 << 8,
}


class ProtocolError(Exception):
    """A message that breaks the protocol; ``code`` is one of the ``E_*`` codes."""

    def __init__(self, code: str, message: str, *, fatal: bool = False):
        super().__init__(message)
        self.code = code
        self.message = message
        self.fatal = fatal  # the byte stream cannot be trusted any more: close the connection


class ConnectionClosed(Exception):
    """The peer closed the connection (cleanly, between messages, or mid-message)."""


class MessageTimeout(Exception):
    """No complete message arrived within the allowed time."""


SOCKET_BUFFER_BYTES = 1 << 22
"""Socket send/receive buffers [bytes]: a whole state message fits, so ``sendall`` never waits
for the peer to drain (Linux starts TCP send buffers at 16 KiB; 150 vehicles ≈ 27 KiB)."""


def set_buffers(sock: socket.socket, size: int = SOCKET_BUFFER_BYTES) -> None:
    """Large send/receive buffers and no Nagle delay (before connect/listen for full effect)."""
    options = [(socket.SOL_SOCKET, socket.SO_SNDBUF, size), (socket.SOL_SOCKET, socket.SO_RCVBUF, size)]
    if sock.family in (socket.AF_INET, socket.AF_INET6):
        options.append((socket.IPPROTO_TCP, socket.TCP_NODELAY, 1))
    for level, opt, value in options:
        try:
            sock.setsockopt(level, opt, value)
        except OSError:  # e.g. capped by net.core.wmem_max: the defaults still work
            pass


# ---- framing ----------------------------------------------------------------------------------
def _pack_array(obj: Any) -> Any:
    """msgpack hook: a numpy array travels as one ``bin`` of its bytes (dtype fixed by the
    sender, see :data:`PACKED_DTYPES`); called only for types msgpack cannot pack itself."""
    if isinstance(obj, np.ndarray):
        return obj.tobytes()
    if isinstance(obj, np.generic):
        return obj.item()
    raise TypeError(f"cannot encode {type(obj).__name__} in a message")


def encode(message: dict[str, Any]) -> bytes:
    """One framed message: length header + MessagePack payload (numpy arrays as ``bin``)."""
    payload = msgpack.packb(message, use_bin_type=True, default=_pack_array)
    return HEADER.pack(len(payload)) + payload


def decode(payload: bytes) -> dict[str, Any]:
    """Payload bytes → message map; raises :class:`ProtocolError` (``malformed``)."""
    try:
        message = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # noqa: BLE001 - msgpack raises several unrelated exception types
        raise ProtocolError(E_MALFORMED, f"payload is not valid MessagePack ({exc})") from None
    if not isinstance(message, dict) or not isinstance(message.get("type"), str):
        raise ProtocolError(E_MALFORMED, "payload must be a map with a string 'type'")
    return message


def send_message(sock: socket.socket, message: dict[str, Any]) -> int:
    """Send one message; returns the bytes written."""
    data = encode(message)
    sock.sendall(data)
    return len(data)


def _recv_exact(sock: socket.socket, n: int, deadline: float | None, started: bool) -> bytes:
    buf = bytearray(n)
    view = memoryview(buf)
    got = 0
    while got < n:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0:
                raise MessageTimeout(f"no complete message within the timeout ({got}/{n} bytes)")
            sock.settimeout(left)
        try:
            k = sock.recv_into(view[got:], n - got)
        except TimeoutError:
            raise MessageTimeout("no complete message within the timeout") from None
        except (ConnectionResetError, BrokenPipeError) as exc:
            raise ConnectionClosed(f"connection reset ({exc})") from None
        if k == 0:
            where = "mid-message" if (started or got) else "between messages"
            raise ConnectionClosed(f"peer closed the connection {where}")
        got += k
    return bytes(buf)


def _wait_readable(sock: socket.socket, spin_s: float) -> None:
    """Poll ``sock`` without sleeping for up to ``spin_s`` [s] (a sleeping thread wakes late)."""
    end = time.perf_counter() + spin_s
    timeout = sock.gettimeout()
    sock.settimeout(0.0)  # with a timeout, every recv would first sleep in poll()
    try:
        while time.perf_counter() < end:
            try:
                sock.recv(1, socket.MSG_PEEK)
                return  # data, or the peer closed: the blocking read reports either
            except BlockingIOError:
                continue
            except OSError:
                return
    finally:
        sock.settimeout(timeout)


def recv_message(
    sock: socket.socket,
    *,
    max_bytes: int = DEFAULT_MAX_MESSAGE_BYTES,
    timeout: float | None = None,
    spin_s: float = 0.0,
) -> dict[str, Any]:
    """Receive and decode one message.

    Raises :class:`ConnectionClosed`, :class:`MessageTimeout` (``timeout`` [s] for the whole
    message), or :class:`ProtocolError`: ``too_large`` after skipping the payload (stream still in
    sync; fatal when the declared length is absurd) or ``malformed``. ``spin_s`` [s]: first poll
    without sleeping for that long (lower latency for a reply that is due soon, at a core's cost).
    """
    deadline = None if timeout is None else time.monotonic() + timeout
    if spin_s > 0:
        _wait_readable(sock, spin_s)
    (length,) = HEADER.unpack(_recv_exact(sock, HEADER.size, deadline, False))
    if length > max_bytes:
        if length > HARD_MAX_DISCARD_BYTES:
            raise ProtocolError(
                E_TOO_LARGE, f"declared length {length} B is not plausible", fatal=True
            )
        left = length
        while left:  # skip the payload in bounded chunks so the next header is found
            left -= len(_recv_exact(sock, min(left, 1 << 16), deadline, True))
        raise ProtocolError(E_TOO_LARGE, f"message of {length} B exceeds the {max_bytes} B limit")
    return decode(_recv_exact(sock, length, deadline, True))


def error_message(code: str, message: str, seq: int | None = None) -> dict[str, Any]:
    """The ``error`` reply."""
    out: dict[str, Any] = {"type": "error", "code": code, "message": message}
    if seq is not None:
        out["seq"] = seq
    return out


# ---- state helpers (both layouts) --------------------------------------------------------------
def pack_columns(columns: dict[str, Any]) -> dict[str, Any]:
    """Columns layout → packed encoding: numeric columns as contiguous arrays of
    :data:`PACKED_DTYPES` (``encode`` sends each as one ``bin``); string columns unchanged."""
    return {key: np.ascontiguousarray(value, dtype=PACKED_DTYPES[key]) if key in PACKED_DTYPES
            else value for key, value in columns.items()}


def unpack_columns(columns: dict[str, Any], dtypes: dict[str, str] | None = None) -> dict[str, Any]:
    """Packed columns as received → numpy arrays (read-only views on the message's bytes);
    ``ego`` becomes bool. ``dtypes``: the ``welcome``'s ``packed_dtypes``."""
    dtypes = dtypes or PACKED_DTYPES
    out = dict(columns)
    for key, dtype in dtypes.items():
        value = out.get(key)
        if isinstance(value, (bytes, bytearray, memoryview)):
            out[key] = np.frombuffer(value, dtype=dtype)
    if isinstance(out.get("ego"), np.ndarray):
        out["ego"] = out["ego"].astype(bool)
    return out


def vehicle_count(vehicles) -> int:
    """Number of vehicles in ``state["vehicles"]`` (records or columns layout)."""
    return len(vehicles["id"]) if isinstance(vehicles, dict) else len(vehicles)


def vehicle_records(vehicles, *, egos_only: bool = False) -> list[dict[str, Any]]:
    """``state["vehicles"]`` as a list of maps whatever the layout (optionally egos only)."""
    if isinstance(vehicles, dict):
        keys = list(vehicles)
        if egos_only:  # build maps for the few egos only, not for every vehicle
            egos = vehicles["ego"]
            rows = (np.flatnonzero(egos).tolist() if isinstance(egos, np.ndarray)
                    else [i for i, is_ego in enumerate(egos) if is_ego])
            return [{k: vehicles[k][i] for k in keys} for i in rows]
        return [dict(zip(keys, row)) for row in zip(*(vehicles[k] for k in keys))]
    return [v for v in vehicles if v["ego"]] if egos_only else list(vehicles)


# ---- message validation -----------------------------------------------------------------------
@dataclass(frozen=True)
class EgoPose:
    """One externally driven vehicle's pose in the client's frame.

    ``x, y`` box centre [m] in the local frame (or lon, lat [deg] in ``wgs84``); ``yaw`` [rad]
    counter-clockwise from east (+x); ``z`` [m]; ``speed`` [m/s] or None (derived by SUMO from the
    displacement); ``signals`` SUMO signal bits or None; ``length``/``width`` [m] used when the
    ego first appears.
    """

    id: str
    x: float
    y: float
    yaw: float
    z: float = 0.0
    speed: float | None = None
    signals: int | None = None
    length: float = 4.6
    width: float = 1.9
    vclass: str = "passenger"


_COORD_LIMIT = {"local": 1.0e7, "wgs84": 360.0}
_VCLASSES = ("passenger", "truck", "bus", "motorcycle", "bicycle", "pedestrian", "delivery")


def _number(obj: dict, key: str, where: str, *, default: Any = ..., lo=None, hi=None) -> Any:
    if key not in obj or obj[key] is None:
        if default is ...:
            raise ProtocolError(E_INVALID, f"{where}: '{key}' is required")
        return default
    value = obj[key]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProtocolError(E_INVALID, f"{where}: '{key}' must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ProtocolError(E_INVALID, f"{where}: '{key}' must be finite")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ProtocolError(E_INVALID, f"{where}: '{key}' = {value} outside [{lo}, {hi}]")
    return value


def parse_hello(message: dict[str, Any]) -> dict[str, Any]:
    """Validate a ``hello``; returns ``{"client", "frame", "protocol", "layout", "encoding"}``."""
    version = message.get("protocol")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(
            E_VERSION, f"server speaks protocol {PROTOCOL_VERSION}, client sent {version!r}"
        )
    frame = message.get("frame", "local")
    if frame not in FRAMES:
        raise ProtocolError(E_INVALID, f"hello: 'frame' must be one of {FRAMES}, got {frame!r}")
    client = message.get("client", "")
    if not isinstance(client, str) or len(client) > 200:
        raise ProtocolError(E_INVALID, "hello: 'client' must be a string of at most 200 characters")
    layout = message.get("layout", "records")
    if layout not in LAYOUTS:
        raise ProtocolError(E_INVALID, f"hello: 'layout' must be one of {LAYOUTS}, got {layout!r}")
    encoding = message.get("encoding", "plain")
    if encoding not in ENCODINGS:
        raise ProtocolError(
            E_INVALID, f"hello: 'encoding' must be one of {ENCODINGS}, got {encoding!r}"
        )
    if encoding == "packed" and layout != "columns":
        raise ProtocolError(E_INVALID, "hello: 'encoding' 'packed' needs 'layout' 'columns'")
    return {"client": client, "frame": frame, "protocol": version, "layout": layout,
            "encoding": encoding}


def parse_step(message: dict[str, Any], expected_seq: int, frame: str) -> list[EgoPose]:
    """Validate a ``step`` message against the expected sequence number; returns its ego poses."""
    seq = message.get("seq")
    if isinstance(seq, bool) or not isinstance(seq, int):
        raise ProtocolError(E_INVALID, f"step: 'seq' must be an integer, got {seq!r}")
    if seq != expected_seq:
        raise ProtocolError(E_OUT_OF_ORDER, f"step seq {seq} received, expected {expected_seq}")
    egos = message.get("egos", [])
    if not isinstance(egos, list):
        raise ProtocolError(E_INVALID, "step: 'egos' must be a list")
    lim = _COORD_LIMIT[frame]
    out: list[EgoPose] = []
    seen: set[str] = set()
    for i, ego in enumerate(egos):
        where = f"step {seq} egos[{i}]"
        if not isinstance(ego, dict):
            raise ProtocolError(E_INVALID, f"{where}: must be a map")
        vid = ego.get("id")
        if not isinstance(vid, str) or not vid or len(vid) > 100 or not vid.isprintable():
            raise ProtocolError(E_INVALID, f"{where}: 'id' must be a non-empty printable string")
        if vid in seen:
            raise ProtocolError(E_INVALID, f"{where}: ego id {vid!r} given twice")
        seen.add(vid)
        signals = ego.get("signals")
        if signals is not None and (
            isinstance(signals, bool) or not isinstance(signals, int) or not 0 <= signals < 1 << 16
        ):
            raise ProtocolError(E_INVALID, f"{where}: 'signals' must be an integer bit set")
        vclass = ego.get("vclass", "passenger")
        if vclass not in _VCLASSES:
            raise ProtocolError(E_INVALID, f"{where}: 'vclass' must be one of {_VCLASSES}")
        out.append(
            EgoPose(
                id=vid,
                x=_number(ego, "x", where, lo=-lim, hi=lim),
                y=_number(ego, "y", where, lo=-lim, hi=lim),
                yaw=_number(ego, "yaw", where, lo=-100.0, hi=100.0),
                z=_number(ego, "z", where, default=0.0, lo=-1e4, hi=1e4),
                speed=_number(ego, "speed", where, default=None, lo=0.0, hi=150.0),
                signals=signals,
                length=_number(ego, "length", where, default=4.6, lo=0.5, hi=30.0),
                width=_number(ego, "width", where, default=1.9, lo=0.3, hi=5.0),
                vclass=vclass,
            )
        )
    return out
