"""Litchi mission CSV (Litchi Mission Hub "Import CSV"), one file per sortie.

Header and columns as Litchi documents them::

    latitude,longitude,altitude(m),heading(deg),curvesize(m),rotationdir,gimbalmode,
    gimbalpitchangle,actiontype1,actionparam1,...,actiontype15,actionparam15,altitudemode,
    speed(m/s),poi_latitude,poi_longitude,poi_altitude(m),poi_altitudemode,
    photo_timeinterval,photo_distinterval

One row per airborne waypoint (the point above home after take-off ... the return above
home; Litchi takes off and lands itself). ``altitude`` is relative to the take-off point
(``altitudemode`` 0), ``heading`` the compass heading in [0, 360), ``curvesize`` (m, Litchi's
"Curved Turns" path mode: the radius of the arc that rounds the corner at the waypoint; 0 makes
the aircraft stop there): 0 where the mission stops (photos, waits, sharp turns), else the
corner cut the timing assumed (``MissionConfig.acceptance_radius``, at most 0.45 of either
adjacent leg so two arcs never overlap), ``gimbalmode`` 2 (interpolate the pitch between
waypoints), ``speed`` the cruise speed of the leg that leaves the waypoint. Actions: ``1`` take a
photo, then ``0`` stay (milliseconds, at most 32767 each, repeated for longer waits) when
the mission holds there. Litchi runs actions only at a waypoint the aircraft stops at, so
missions for Litchi stop at every photo (:attr:`FormatLimits.photo_stop`). No POI, no interval
photos.

Limits (DJI waypoint missions that Litchi flies): at most 99 waypoints, legs of at most
2000 m, speeds up to 15 m/s, altitudes in [-200, 500] m.
"""

from __future__ import annotations

import math

import numpy as np

from planner.mission import FormatLimits, Mission, ResolvedMissionConfig, MissionError, compass_heading_deg

EXTENSION = "csv"
PER_SORTIE = True
N_ACTIONS = 15
HEADER = ",".join(
    [
        "latitude",
        "longitude",
        "altitude(m)",
        "heading(deg)",
        "curvesize(m)",
        "rotationdir",
        "gimbalmode",
        "gimbalpitchangle",
    ]
    + [f"action{kind}{i}" for i in range(1, N_ACTIONS + 1) for kind in ("type", "param")]
    + [
        "altitudemode",
        "speed(m/s)",
        "poi_latitude",
        "poi_longitude",
        "poi_altitude(m)",
        "poi_altitudemode",
        "photo_timeinterval",
        "photo_distinterval",
    ]
)
ACTION_STAY, ACTION_PHOTO = 0, 1
LIMITS = FormatLimits(
    name="Litchi",
    max_items=99,
    max_leg_length=2000.0,
    max_speed=15.0,
    altitude_range=(-200.0, 500.0),
    gimbal_pitch_range=(-math.pi / 2, math.radians(30.0)),
    max_hold=(N_ACTIONS - 1) * 32.767,  # stay actions of at most 32.767 s, one action left for a photo
    photo_stop=True,
)


def limits(firmware: str) -> FormatLimits:
    return LIMITS


def item_count(sortie: Mission, *, firmware: str, config: ResolvedMissionConfig) -> int:
    return len(sortie.flown_waypoints())


def render(sortie: Mission, geo, *, firmware: str, config: ResolvedMissionConfig) -> bytes:
    lat, lon, rel, _ = geo.relative(sortie)
    idx = sortie.flown_waypoints()
    heading = compass_heading_deg(sortie.heading)
    pitch = np.clip(np.degrees(sortie.pitch), -90.0, 30.0)
    legs = sortie.leg_length
    rows = [HEADER]
    for j, k in enumerate(idx):
        passed = sortie.v_junction[k] > 1e-9 and sortie.hold[k] <= 0 and 0 < j < len(idx) - 1
        near = min(legs[k], legs[k + 1]) if k + 1 < len(sortie) else 0.0
        curve = min(config.acceptance_radius, 0.45 * near) if passed else 0.0
        nxt = idx[j + 1] if j + 1 < len(idx) else k
        speed = float(np.clip(sortie.speed[nxt], 0.1, LIMITS.max_speed)) if nxt != k else 0.0
        actions = []
        if sortie.photo[k]:
            actions.append((ACTION_PHOTO, 0))
        wait_ms = int(round(sortie.hold[k] * 1000))
        while wait_ms > 0:  # one stay action holds at most 32767 ms
            if len(actions) == N_ACTIONS:
                raise MissionError(
                    sortie.uav,
                    int(k),
                    "hold",
                    f"a wait of {sortie.hold[k]:.0f} s does not fit "
                    f"in Litchi's {N_ACTIONS} actions of at most 32.767 s",
                )
            actions.append((ACTION_STAY, min(wait_ms, 32767)))
            wait_ms -= 32767
        actions += [(-1, 0)] * (N_ACTIONS - len(actions))
        rows.append(
            ",".join(
                [
                    f"{lat[k]:.10f}",
                    f"{lon[k]:.10f}",
                    f"{rel[k]:.3f}",
                    f"{heading[k]:.2f}",
                    f"{curve:.2f}",
                    "0",
                    "2",
                    f"{pitch[k]:.2f}",
                    *(f"{a},{p}" for a, p in actions),
                    "0",
                    f"{speed:.3f}",
                    "0",
                    "0",
                    "0",
                    "0",
                    "-1",
                    "-1",
                ]
            )
        )
    return ("\n".join(rows) + "\n").encode("ascii")
