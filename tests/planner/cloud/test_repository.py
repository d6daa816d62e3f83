"""The shared repository: update rule (seed 7.16), serialisation, validation."""

import threading

import numpy as np
import pytest

from planner.cloud.repository import CloudError, CloudRepository, InMemoryRepository


def test_access_applies_clamped_update_and_returns_a_copy():
    repo = InMemoryRepository(np.array([5.0, 1.0, 0.0]))
    out = repo.access(0, np.array([2.0, 3.0, 1.0]), t=1.5)
    np.testing.assert_allclose(out, [3.0, 0.0, 0.0])
    out[0] = 99.0  # the caller's copy must not alias the repository
    np.testing.assert_allclose(repo.estimates(), [3.0, 0.0, 0.0])
    assert repo.access_log[-1].agent == 0 and repo.access_log[-1].t == 1.5
    assert repo.access_log[-1].uploaded == pytest.approx(6.0)
    assert repo.access_log[-1].remaining == pytest.approx(3.0)


def test_scalar_initial_and_protocol():
    repo = InMemoryRepository(100.0, n_landmarks=4)
    assert isinstance(repo, CloudRepository)
    np.testing.assert_allclose(repo.estimates(), np.full(4, 100.0))
    with pytest.raises(CloudError, match="n_landmarks"):
        InMemoryRepository(1.0)


@pytest.mark.parametrize(
    "bad, match", [(np.ones(2), "shape"), (np.array([1.0, -1.0, 0.0]), ">= 0"), (np.array([np.nan, 0, 0]), "finite")]
)
def test_malformed_contributions_rejected(bad, match):
    repo = InMemoryRepository(np.ones(3))
    with pytest.raises(CloudError, match=match):
        repo.access(1, bad, t=0.0)
    np.testing.assert_allclose(repo.estimates(), np.ones(3))
    assert repo.access_log == []


def test_estimates_never_increase_and_order_of_uploads_does_not_matter():
    rng = np.random.default_rng(3)
    uploads = rng.exponential(2.0, size=(20, 50))
    a = InMemoryRepository(np.full(50, 10.0))
    b = InMemoryRepository(np.full(50, 10.0))
    prev = a.estimates()
    for k, c in enumerate(uploads):
        cur = a.access(k % 3, c, t=k)
        assert np.all(cur <= prev)
        prev = cur
    for k, c in enumerate(uploads[::-1]):
        b.access(k % 3, c, t=k)
    # max(0, x - a - b) is order independent for nonnegative uploads.
    np.testing.assert_allclose(a.estimates(), b.estimates())


def test_concurrent_accesses_are_serialised():
    m = 2000
    repo = InMemoryRepository(np.full(m, 1e6))
    c = np.full(m, 1.0)

    def worker(agent):
        for k in range(200):
            repo.access(agent, c, t=k)

    threads = [threading.Thread(target=worker, args=(i,)) for i in range(4)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    # No lost update: every one of the 800 uploads is accounted for.
    np.testing.assert_allclose(repo.estimates(), np.full(m, 1e6 - 800))
    assert len(repo.access_log) == 800
    remaining = [a.remaining for a in repo.access_log]
    assert all(x > y for x, y in zip(remaining, remaining[1:]))
