"""3D base maps of a built SUMO network: USD (default), OpenDRIVE and glTF, plus animated traffic.

Geometry comes from the same ``.net.xml`` the simulation uses (read with sumolib), so lane ids,
junction ids and coordinates agree with SUMO by construction. OSM building footprints are
extruded when the extract has any.

**Frame of every output** (see :mod:`citysim_twin.export.frame`): local transverse Mercator
metres, x east, y north, z up, centred on the site's georeference origin; ``local = SUMO net
coordinates − netOffset``; WGS84 through the proj string stored on the stage (custom layer data
``citysimTwin:georeference`` and the ``/World/CesiumGeoreference`` prim). glTF is the same frame
turned Y-up. :func:`usd_frame` gives the Georeference of a built network's export.

Modules: ``netgeom`` (read the net), ``mesh`` (the triangle mesh), ``strips``/``polygons``
(vectorised meshing), ``scene`` (what goes in the map), ``usd_stage``/``traffic``/``formats``
(writers), ``validate`` (checks), ``pipeline`` (the recipe, :func:`export_network`), ``names``
(reversible prim names), ``osm_buildings`` (footprints).
"""

from citysim_twin.export.frame import FRAME_DESCRIPTION, usd_frame
from citysim_twin.export.pipeline import ExportResult, export_network

__all__ = ["FRAME_DESCRIPTION", "ExportResult", "export_network", "usd_frame"]
