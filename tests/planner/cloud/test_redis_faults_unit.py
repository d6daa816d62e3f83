"""Sequenced accesses and the agent's link against a real redis-server that goes away and
comes back without its data. Expected estimates are computed here, independently:
``max(0, C* - sum of every contribution)`` (what one uninterrupted server would hold)."""

import time
import uuid

import numpy as np
import pytest

from planner.cloud.redis_repository import (
    RedisRepository,
    RepositoryRolledBack,
    RepositoryUnavailable,
    connect,
)
from planner.distributed.link import AgentLink
from tests.support.redis_faults import restartable_redis


def _mission() -> str:
    return f"u-{uuid.uuid4().hex[:8]}"


def test_a_sequenced_access_is_applied_once_and_a_rolled_back_server_says_so(redis_url):
    repo = RedisRepository.create(redis_url, _mission(), np.full(4, 5.0))
    c = np.array([1.0, 0.0, 2.0, 0.5])
    first = repo.access(0, c, 1.0, seq=1, acknowledged=0)
    again = repo.access(0, c, 1.0, seq=1, acknowledged=0)  # the same access, retried (lost reply)
    np.testing.assert_array_equal(first, [4.0, 5.0, 3.0, 4.5])
    np.testing.assert_array_equal(again, first)
    assert len(repo.access_log) == 1
    with pytest.raises(RepositoryRolledBack) as info:  # the agent saw 2 applied; the server holds 1
        repo.access(0, c, 2.0, seq=3, acknowledged=2)
    assert info.value.acknowledged == 1
    assert repo.applied(0) == 1 and repo.applied(7) == 0


def test_an_unreachable_server_fails_fast_with_explicit_timeouts():
    client = connect("redis://127.0.0.1:9/0", connect_timeout=0.5)  # discard port: refused
    kw = client.connection_pool.connection_kwargs
    assert kw["socket_timeout"] > 0 and kw["socket_connect_timeout"] == 0.5 and kw["health_check_interval"] > 0
    t0 = time.monotonic()
    with pytest.raises(RepositoryUnavailable, match="unreachable"):
        RedisRepository("redis://127.0.0.1:9/0", "m", client=client)
    assert time.monotonic() - t0 < 3.0


def test_the_link_keeps_flying_offline_and_restores_a_server_that_lost_everything():
    C = 10.0
    M = 6
    rng = np.random.default_rng(3)
    contributions = [rng.uniform(0.0, 1.5, M) for _ in range(6)]
    with restartable_redis(persistence=False) as server:
        mission = _mission()
        repo = RedisRepository.create(server.url, mission, np.full(M, C))

        def recreate():
            client = repo.client
            client.set(f"inspection:{mission}:est", np.full(M, C, dtype="<f8").tobytes(), nx=True)
            client.hsetnx(f"inspection:{mission}:meta", "n_landmarks", M)

        link = AgentLink(repo, 0, recreate=recreate)
        for c in contributions[:2]:
            link.access(0, c, 1.0)
        link.send("poses", {"data": "{}"})
        server.stop()
        # Offline: the agent's own view, the contributions kept.
        own = link.access(0, contributions[2], 2.0)
        np.testing.assert_allclose(own, np.maximum(C - sum(contributions[:3]), 0.0))
        assert not link.online and link.offline_accesses == 1
        server.start()  # empty: a restart without persistence
        time.sleep(2.6)  # past the link's backoff delay
        est = link.access(0, contributions[3], 3.0)
        expected = np.maximum(C - sum(contributions[:4]), 0.0)
        np.testing.assert_allclose(est, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(repo.estimates(), expected, rtol=0, atol=1e-12)
        assert link.online and link.outages and link.outages[0]["rolled_back"]
        # The pose batch published before the loss was published again.
        kinds = [f["kind"] for _, f in repo.read_events()]
        assert kinds.count(b"poses") == 1 and kinds.count(b"access") == 1
        # And on as usual afterwards.
        for c in contributions[4:]:
            link.access(0, c, 4.0)
        np.testing.assert_allclose(repo.estimates(), np.maximum(C - sum(contributions), 0.0), rtol=0, atol=1e-12)
