"""The co-simulation frame: poses exchanged with the client, in the export's local frame.

The USD/OpenDRIVE export uses the **local** transverse Mercator of the site (east, north, up) [m],
i.e. SUMO net coordinates minus the net's ``netOffset``; its georeference (PROJ string, origin
lat/lon) is on the stage. The bridge uses exactly that frame, so a pose received from or sent to a
driving simulator sits on the exported base map with no further transform. ``wgs84`` (lon, lat
[deg]) is offered on request. Yaw is [rad] counter-clockwise from east (+x); SUMO's vehicle angle
is a compass bearing [deg] in the same grid, so ``yaw = radians(90 - angle)``.

Pose conventions: the client's and the server's poses are the **centre of the vehicle's box**;
SUMO positions the front-bumper centre, so the shift by ``length / 2`` along the heading lives here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from citysim_twin.geo import Georeference, wrap_angle
from citysim_twin.tracks import centre_from_front, front_from_centre

AXES = "x east, y north, z up [m]; yaw [rad] counter-clockwise from +x (east)"


@dataclass(frozen=True)
class CosimFrame:
    """Conversions between SUMO net coordinates and the client's frame (``local`` or ``wgs84``)."""

    georef: Georeference

    @property
    def net_offset(self) -> tuple[float, float]:
        return self.georef.net_offset

    def describe(self) -> dict:
        """Frame description for the handshake (JSON/MessagePack friendly)."""
        return {
            "name": "local",
            "description": "local transverse Mercator of the site = SUMO net coords - netOffset",
            "proj4": self.georef.proj4,
            "origin_lat": self.georef.origin_lat,
            "origin_lon": self.georef.origin_lon,
            "origin_height_m": 0.0,
            "net_offset": [float(v) for v in self.net_offset],
            "axes": AXES,
            "pose_reference": "centre of the vehicle's bounding box, at ground level",
            "approximate_georeference": bool(self.georef.approximate),
        }

    # ---- positions -------------------------------------------------------------------------
    def sumo_to_frame(self, x, y, frame: str = "local") -> tuple[np.ndarray, np.ndarray]:
        """SUMO net [m] → local [m] or (lon, lat) [deg]."""
        e, n = self.georef.sumo_to_local(x, y)
        return self.georef.local_to_wgs84(e, n) if frame == "wgs84" else (e, n)

    def frame_to_sumo(self, x, y, frame: str = "local") -> tuple[np.ndarray, np.ndarray]:
        """Local [m] or (lon, lat) [deg] → SUMO net [m]."""
        if frame == "wgs84":
            x, y = self.georef.wgs84_to_local(x, y)
        return self.georef.local_to_sumo(x, y)

    # ---- angles and the bumper shift -------------------------------------------------------
    @staticmethod
    def yaw_to_angle(yaw_rad: float) -> float:
        """Yaw [rad, CCW from east] → SUMO angle [deg, clockwise from north] in [0, 360)."""
        return (90.0 - math.degrees(yaw_rad)) % 360.0

    @staticmethod
    def angle_to_yaw(angle_deg):
        """SUMO angle [deg] → yaw [rad] in (−π, π]."""
        return wrap_angle(np.radians(90.0 - np.asarray(angle_deg, float)))

    @staticmethod
    def centre_to_front(x, y, yaw, length):
        """Box centre → front-bumper centre [m] (same frame), heading ``yaw`` [rad]."""
        return front_from_centre(x, y, yaw, length)

    @staticmethod
    def front_to_centre(x, y, yaw, length):
        """Front-bumper centre → box centre [m]."""
        return centre_from_front(x, y, yaw, length)
