"""MAVLink ``QGC WPL 110`` ``.waypoints`` text missions (Mission Planner, MAVProxy,
QGroundControl), one sortie per file.

First line ``QGC WPL 110``; then one tab-separated row of 12 columns per item::

    INDEX  CURRENT  FRAME  COMMAND  P1  P2  P3  P4  LAT  LON  ALT  AUTOCONTINUE

Row 0 is the home position (``FRAME`` 0 = global, ``ALT`` absolute: the ``--home``
altitude of the local origin shifted by the home's local height, same datum as the
``--home`` value). The other rows are the items of :mod:`planner.export._mavlink` with
altitudes relative to home (``FRAME`` 3). Coordinates are written with 10 decimals (about
10 micrometres; pymavlink's own writer keeps 6, i.e. 0.1 m); NaN ("no change") as ``nan``.
"""

from __future__ import annotations

import math

from planner.export import _mavlink
from planner.export._mavlink import held_settings, item_count, limits  # noqa: F401 (format interface)
from planner.mission import Mission, ResolvedMissionConfig

EXTENSION = "waypoints"
PER_SORTIE = True


def _num(x: float, decimals: int) -> str:
    x = float(x)
    return "nan" if math.isnan(x) else f"{x:.{decimals}f}"


def render(sortie: Mission, geo, *, firmware: str, config: ResolvedMissionConfig) -> bytes:
    lat, lon, rel, home = geo.relative(sortie)
    items = _mavlink.mission_items(sortie, lat, lon, rel, firmware=firmware, config=config)
    rows = [
        "QGC WPL 110",
        "\t".join(
            [
                "0",
                "1",
                str(_mavlink.MAV_FRAME_GLOBAL),
                str(_mavlink.NAV_WAYPOINT),
                "0",
                "0",
                "0",
                "0",
                _num(home[0], 10),
                _num(home[1], 10),
                _num(home[2], 4),
                "1",
            ]
        ),
    ]
    for seq, item in enumerate(items, start=1):
        p = item.params
        rows.append(
            "\t".join(
                [
                    str(seq),
                    "0",
                    str(item.frame),
                    str(item.command),
                    *(_num(v, 6) for v in p[:4]),
                    _num(p[4], 10),
                    _num(p[5], 10),
                    _num(p[6], 4),
                    "1",
                ]
            )
        )
    return ("\n".join(rows) + "\n").encode("ascii")
