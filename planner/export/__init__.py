"""Mission export: one module per format, one file per UAV (or per sortie), a zip when several.

Formats (``FORMATS``; each module has ``EXTENSION``, ``PER_SORTIE``, ``limits(firmware)``,
``item_count(sortie, firmware=, config=)`` and ``render(mission, geo, firmware=, config=) -> bytes``):

=========== ============================ ==================================================
format      module                       file
=========== ============================ ==================================================
plan        :mod:`.qgc_plan`             QGroundControl ``.plan`` (JSON), one per sortie
waypoints   :mod:`.mavlink_wpl`          MAVLink ``QGC WPL 110`` text, one per sortie
kmz         :mod:`.dji_wpml`             DJI WPML ``.kmz`` (template.kml + waylines.wpml), one per sortie
litchi      :mod:`.litchi`               Litchi mission hub CSV, one per sortie
csv         :mod:`.local_csv`            waypoints in the local ENU frame, one per UAV (all sorties)
json        :mod:`.local_json`           the same as JSON, one per UAV
=========== ============================ ==================================================

Geo-referencing. ``--home LAT,LON,ALT`` is the WGS84 position of the local frame's origin
(the structure's ``(0, 0, 0)``). Local ENU points are converted with ``pymap3d.enu2geodetic``
(exact ellipsoidal ENU, no flat-earth approximation). ALT may be an ellipsoidal or an AMSL
altitude: the geoid is flat to far better than a centimetre over a site, so every relative
altitude below is the same either way and absolute altitudes simply keep the datum of ALT.
The take-off point ("home") of a UAV is its start position projected to the ground
(``MissionConfig.ground_z``), so its absolute altitude is ``ALT + ground_z`` (+ the curvature
drop, sub-millimetre near the origin).

Altitude semantics per format:

- ``plan``: item altitudes are relative to the UAV's home (``MAV_FRAME_GLOBAL_RELATIVE_ALT``,
  ``AltitudeMode`` 1); ``plannedHomePosition`` holds the home's absolute altitude in the datum
  of ALT. The geofence ceiling is not part of the format (set ``GF_MAX_VER_DIST`` on PX4,
  ``FENCE_ALT_MAX`` on ArduPilot).
- ``waypoints``: row 0 is home with an absolute altitude (frame 0, datum of ALT); every
  other row is relative to home (frame 3).
- ``kmz``: ``heightMode`` / ``executeHeightMode`` ``relativeToStartPoint``: heights relative to
  the take-off point. DJI aircraft take off from where they are, so put each UAV on its home.
- ``litchi``: ``altitudemode`` 0, altitude relative to the take-off point.
- ``csv`` / ``json``: the local ENU frame of the plan in metres (``z`` as planned, no
  geo-referencing; ``--home`` not needed) plus ``altitude`` above home.

Every export is validated first (:func:`planner.mission.validate_missions`, with the
format's limits) and written to a temporary name, then renamed: a rejected mission leaves no
file behind.

Modules: one per format (above); :mod:`.pipeline` builds, validates and writes the missions of a
plan folder (:func:`export_plan_dir`); :mod:`planner.mission.summary` is the pre-flight summary.
"""

from planner.export.formats import FORMATS, LOCAL_FORMATS, GeoReference, format_module, zip_bytes
from planner.export.pipeline import (
    export_missions,
    export_plan_dir,
    file_names,
    load_plan_dir,
    mission_figures,
    render_missions,
    write_export,
)

__all__ = [
    "FORMATS",
    "LOCAL_FORMATS",
    "GeoReference",
    "format_module",
    "render_missions",
    "write_export",
    "export_missions",
    "export_plan_dir",
    "load_plan_dir",
    "mission_figures",
    "file_names",
    "zip_bytes",
]
