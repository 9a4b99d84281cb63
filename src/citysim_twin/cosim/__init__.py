"""Lockstep co-simulation of SUMO with an external driving simulator (CARLA, Unity, …).

``protocol`` (wire format, versioned), ``frame`` (export-frame conversions), ``server`` (socket
and state machine), ``recorder`` (outputs), ``client`` (:class:`Client`, for users). This package
never imports libsumo: the SUMO side is :mod:`citysim_twin.cosim.engine`. Spec:
``docs/cosim_protocol.md``.
"""

from citysim_twin.cosim.client import Client, ServerError, vehicles_by_id
from citysim_twin.cosim.protocol import PROTOCOL_VERSION, ProtocolError

__all__ = ["PROTOCOL_VERSION", "Client", "ProtocolError", "ServerError", "vehicles_by_id"]
