"""Fixtures for the web app tests: a real server under uvicorn on a loopback port
(:mod:`tests.support.live_server`), small structure files, and a small fast scenario."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.live_server import (
    ROOT,  # noqa: F401
    LiveServer,
    free_port,  # noqa: F401
    long_scenario,  # noqa: F401
    read_sse,  # noqa: F401 (re-exported)
    sinusoid_mesh_bytes,
    small_scenario,  # noqa: F401
    submit_long_and_small,  # noqa: F401
    upload,  # noqa: F401
    wait_progress,  # noqa: F401
    wait_state,  # noqa: F401
)


@pytest.fixture
def live_server(tmp_path):
    """Start servers on demand (``live_server(**settings)``); all are stopped at the end."""
    servers = []

    def start(data_dir: Path | None = None, **settings) -> LiveServer:
        server = LiveServer(data_dir or tmp_path / "data", **settings)
        servers.append(server)
        return server.start()

    yield start
    for server in servers:
        server.stop()


@pytest.fixture(scope="session")
def sinusoid_stl(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("structures") / "sinusoid.stl"
    path.write_bytes(sinusoid_mesh_bytes())
    return path
