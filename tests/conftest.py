"""Fixtures shared by the whole suite."""

import pytest

from tests.support.redis_server import redis_server


@pytest.fixture(scope="session")
def redis_url():
    """URL of a real redis-server on a free loopback port, for the whole test session."""
    with redis_server() as url:
        yield url
