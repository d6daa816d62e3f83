"""An offline MAVSDK link for the mission importer tests: a fake autopilot over loopback UDP.

MAVSDK's ``MissionRaw`` plugin (and with it ``import_qgroundcontrol_mission`` /
``import_mission_planner_mission``) needs a connected ``System``. A second MAVSDK instance
configured as an autopilot component sends heartbeats to the ground-station instance over
a free loopback UDP port, which is all that discovery needs; nothing leaves the machine.
"""

from __future__ import annotations

import contextlib
import socket


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _connect(gcs, autopilot, timeout_s: float):
    """Link the ground station to the fake autopilot over a free loopback UDP port; the System."""
    from mavsdk import ConnectionResult

    port = _free_udp_port()
    if gcs.add_any_connection(f"udpin://127.0.0.1:{port}") != ConnectionResult.SUCCESS:
        raise RuntimeError("MAVSDK: cannot listen on loopback UDP")
    if autopilot.add_any_connection(f"udpout://127.0.0.1:{port}") != ConnectionResult.SUCCESS:
        raise RuntimeError("MAVSDK: cannot open the fake autopilot's UDP link")
    system = gcs.first_autopilot(timeout_s)
    if system is None:
        raise RuntimeError(f"MAVSDK: the fake autopilot was not discovered within {timeout_s} s")
    return system


@contextlib.contextmanager
def mission_raw_link(timeout_s: float = 10.0):
    """Yield a ``mavsdk.plugins.mission_raw.MissionRaw`` bound to a fake autopilot."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw

    autopilot = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    try:
        system = _connect(gcs, autopilot, timeout_s)
        yield MissionRaw(system)
    finally:
        gcs.destroy()
        autopilot.destroy()


@contextlib.contextmanager
def mission_upload_link(timeout_s: float = 10.0):
    """Yield ``(MissionRaw, received)``: a ground-station ``MissionRaw`` bound to a fake
    autopilot that runs MAVSDK's ``MissionRawServer`` (the MAVLink mission protocol's
    receiving side); ``received`` is a list that each completed upload appends its items to."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.mission_raw import MissionRaw
    from mavsdk.plugins.mission_raw_server import MissionRawServer

    autopilot = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    gcs = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    received: list = []
    server = None
    try:
        server = MissionRawServer(autopilot.server_component())
        # The callback gets (result, MissionPlan, ...): keep the received items.
        server.subscribe_incoming_mission(lambda result, plan, *_: received.append(list(plan.mission_items)))
        system = _connect(gcs, autopilot, timeout_s)
        yield MissionRaw(system), received
    finally:
        if server is not None:
            server.destroy()
        gcs.destroy()
        autopilot.destroy()
