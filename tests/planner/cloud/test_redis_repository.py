"""The Redis repository: same results as the in-memory one, atomic under concurrency."""

import multiprocessing as mp
import uuid

import numpy as np
import pytest

from planner.cloud.repository import CloudError, InMemoryRepository
from planner.cloud.redis_repository import RedisRepository


def _mission() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


def test_matches_in_memory_repository_bit_for_bit(redis_url):
    rng = np.random.default_rng(0)
    initial = rng.uniform(0.5, 2.0, size=500)
    remote = RedisRepository.create(redis_url, _mission(), initial)
    local = InMemoryRepository(initial.copy())
    for k in range(40):
        c = rng.exponential(0.05, size=500) * (rng.random(500) < 0.3)
        agent = int(rng.integers(4))
        np.testing.assert_array_equal(remote.access(agent, c, 0.1 * k), local.access(agent, c, 0.1 * k))
    np.testing.assert_array_equal(remote.estimates(), local.estimates())
    assert [(a.agent, a.t) for a in remote.access_log] == [(a.agent, a.t) for a in local.access_log]
    assert remote.access_log[-1].remaining == pytest.approx(local.total(), rel=1e-12)


def _hammer(url: str, mission: str, agent: int, n_access: int, seed: int) -> np.ndarray:
    repo = RedisRepository(url, mission)
    rng = np.random.default_rng(seed)
    total = np.zeros(repo.n_landmarks)
    for k in range(n_access):
        c = rng.uniform(0.0, 0.001, size=repo.n_landmarks)
        repo.access(agent, c, float(k))
        total += c
    return total


def test_concurrent_accesses_from_many_processes_lose_no_update(redis_url):
    mission = _mission()
    M, n_proc, n_access = 2000, 8, 60
    initial = np.full(M, 10.0)
    repo = RedisRepository.create(redis_url, mission, initial)
    ctx = mp.get_context("spawn")
    with ctx.Pool(n_proc) as pool:
        totals = pool.starmap(_hammer, [(redis_url, mission, i, n_access, 100 + i) for i in range(n_proc)])
    uploaded = np.sum(totals, axis=0)
    # With nonnegative contributions the floored sequence equals max(0, C - sum(c)) in any
    # order, so any lost update would show up here.
    np.testing.assert_allclose(repo.estimates(), np.maximum(0.0, initial - uploaded), rtol=0, atol=1e-9)
    log = repo.access_log
    assert len(log) == n_proc * n_access
    assert sorted({a.agent for a in log}) == list(range(n_proc))


def test_missions_are_namespaced(redis_url):
    a = RedisRepository.create(redis_url, _mission(), np.ones(10))
    b = RedisRepository.create(redis_url, _mission(), np.full(10, 5.0))
    a.access(0, np.full(10, 0.5), 0.0)
    np.testing.assert_array_equal(b.estimates(), np.full(10, 5.0))
    np.testing.assert_array_equal(a.estimates(), np.full(10, 0.5))


def test_estimates_are_floored_at_zero(redis_url):
    repo = RedisRepository.create(redis_url, _mission(), np.array([1.0, 2.0]))
    np.testing.assert_array_equal(repo.access(0, np.array([3.0, 0.5]), 0.0), [0.0, 1.5])


def test_bad_accesses_are_rejected(redis_url):
    mission = _mission()
    repo = RedisRepository.create(redis_url, mission, np.ones(4))
    with pytest.raises(CloudError, match="shape"):
        repo.access(0, np.ones(3), 0.0)
    with pytest.raises(CloudError, match=">= 0"):
        repo.access(0, -np.ones(4), 0.0)
    with pytest.raises(CloudError, match="already exists"):
        RedisRepository.create(redis_url, mission, np.ones(4))
    with pytest.raises(CloudError, match="redis://"):
        RedisRepository("http://example.invalid", "m")
    np.testing.assert_array_equal(repo.estimates(), np.ones(4))


def test_poses_and_statuses_round_trip(redis_url):
    repo = RedisRepository.create(redis_url, _mission(), np.ones(3))
    for k in range(5):
        repo.publish_pose(2, {"t": k * 0.5, "p": [k, 0, 1], "n": [1, 0, 0], "mode": "gradient"})
    entries = repo.read_poses(2)
    assert [e[1]["t"] for e in entries] == [0.0, 0.5, 1.0, 1.5, 2.0]
    later = repo.read_poses(2, after=entries[2][0])
    assert [e[1]["t"] for e in later] == [1.5, 2.0]
    repo.set_status(2, {"mode": "done", "finished": True})
    assert repo.statuses() == {2: {"mode": "done", "finished": True}}


def test_a_shared_value_is_the_first_one_written_and_goes_with_the_mission(redis_url):
    """Two agents share what each computed: both get the first; deleting the mission removes it."""
    mission = _mission()
    first, second = RedisRepository.create(redis_url, mission, np.ones(4)), RedisRepository(redis_url, mission)
    assert first.share("plan", b"\x00one") == b"\x00one"
    assert second.share("plan", b"two") == b"\x00one"
    assert second.share("other", b"two") == b"two"  # names are separate
    first.delete()
    assert RedisRepository(redis_url, mission).share("plan", b"three") == b"three"
