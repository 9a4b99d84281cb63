"""The local frame of every exported mesh, and how it maps to SUMO and WGS84.

**Frame** (the contract the co-simulation part relies on): right-handed, Z up, metres; x = east,
y = north of the *local transverse Mercator* centred on the site origin
(``Georeference.proj4``: ``+proj=tmerc +lat_0=<origin_lat> +lon_0=<origin_lon> +k=1``). A point
of the USD stage is therefore::

    local (E, N) = SUMO net (x, y) − netOffset        # netOffset from the net's <location>
    (lon, lat)   = Georeference.local_to_wgs84(E, N)  # pyproj, always_xy
    site (x, y)  = Georeference.local_to_site(E, N)   # the canonical track frame

z is the SUMO elevation [m] (0 for flat nets). Heading in the local frame = site heading +
``Georeference.rotation_rad`` (counter-clockwise from east).
"""

from __future__ import annotations

import logging
import re

from citysim_twin.errors import UserInputError
from citysim_twin.geo import Georeference
from citysim_twin.network.netxml import read_location
from citysim_twin.units import FT_TO_M

log = logging.getLogger(__name__)

_LAT = re.compile(r"\+lat_0=(-?[0-9.]+)")
_LON = re.compile(r"\+lon_0=(-?[0-9.]+)")

FRAME_DESCRIPTION = (
    "local transverse Mercator metres (x east, y north, z up) centred on the georeference origin; "
    "local = SUMO net coordinates - netOffset; WGS84 via the proj string"
)


def proj_origin(proj: str | None) -> tuple[float, float] | None:
    """(lat_0, lon_0) [deg] of a ``+proj=tmerc`` string, else None."""
    lat, lon = _LAT.search(proj or ""), _LON.search(proj or "")
    if "+proj=tmerc" not in (proj or "") or not lat or not lon:
        return None
    return float(lat.group(1)), float(lon.group(1))


def georeference_for_net(
    proj: str, net_offset: tuple[float, float], site: Georeference | None = None
) -> Georeference:
    """The georeference of a net's local frame.

    The site's georeference (``site``) is used, with the net's offset, when the net was built
    with its projection (or has none, e.g. ``netgenerate`` output). A net with its own local
    ``+proj=tmerc`` is georeferenced from that string (site frame = local frame). A net with
    neither is an error.
    """
    origin = proj_origin(proj)
    if site is not None:
        if origin is None or (abs(origin[0] - site.origin_lat) < 1e-7
                              and abs(origin[1] - site.origin_lon) < 1e-7):
            return site.with_net_offset(net_offset)
        log.warning("the net's projection %r is not the site's; using the net's", proj)
    if origin is None:
        raise UserInputError(
            f"the network has no local tmerc projection (projParameter {proj!r}); build it with "
            "--proj '+proj=tmerc +lat_0=... +lon_0=...' or export it for a site (scenario)"
        )
    return Georeference(
        origin_lat=origin[0],
        origin_lon=origin[1],
        ft_per_px=1.0 / FT_TO_M,
        rotation_rad=0.0,
        translation_m=(0.0, 0.0),
        net_offset=(float(net_offset[0]), float(net_offset[1])),
    )


def usd_frame(built_network) -> tuple[Georeference, str]:
    """(Georeference, description) of the frame the USD export of ``built_network`` uses.

    ``built_network`` is a :class:`citysim_twin.network.BuiltNetwork` (anything with ``georef``
    and ``net_file``); the georeference carries the net's netOffset.
    """
    location = read_location(built_network.net_file)
    georef = georeference_for_net(location.proj, location.net_offset, getattr(built_network, "georef", None))
    return georef, FRAME_DESCRIPTION
