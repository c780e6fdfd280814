import numpy as np
import pytest

from harvest.control.time_parameterisation import TrajectoryError, time_parameterise
from harvest.core.header import Header


def _traj(path, vmax, amax):
    names = tuple(f"j{i}" for i in range(path.shape[1]))
    return time_parameterise(path, names, vmax, amax, Header(0, "base"))


def test_limits_waypoints_and_rest(rng):
    path = rng.uniform(-1.5, 1.5, size=(6, 4))
    vmax, amax = np.array([1.0, 0.5, 2.0, 1.0]), np.array([2.0, 1.0, 3.0, 0.5])
    tr = _traj(path, vmax, amax)
    assert np.all(np.abs(tr.qd) <= vmax * (1 + 1e-9))
    assert np.all(np.abs(tr.qdd) <= amax * (1 + 1e-9))
    np.testing.assert_allclose(tr.q[0], path[0])
    np.testing.assert_allclose(tr.q[-1], path[-1])
    assert np.allclose(tr.qd[0], 0) and np.allclose(tr.qd[-1], 0)
    # Every waypoint is visited: some sample equals it.
    for w in path:
        assert np.min(np.max(np.abs(tr.q - w), axis=1)) < 1e-9


def test_samples_stay_on_the_straight_segments(rng):
    path = rng.uniform(-1, 1, size=(4, 3))
    tr = _traj(path, np.ones(3), np.ones(3))
    seg_dist = []
    for q in tr.q:
        d = []
        for a, b in zip(path[:-1], path[1:]):
            s = np.clip(np.dot(q - a, b - a) / np.dot(b - a, b - a), 0, 1)
            d.append(np.linalg.norm(a + s * (b - a) - q))
        seg_dist.append(min(d))
    assert max(seg_dist) < 1e-9


def test_velocity_is_consistent_with_positions(rng):
    path = rng.uniform(-1, 1, size=(3, 2))
    tr = _traj(path, np.ones(2), np.ones(2) * 2)
    mid_v = 0.5 * (tr.qd[1:] + tr.qd[:-1])
    fd = np.diff(tr.q, axis=0) / np.diff(tr.times)[:, None]
    assert np.max(np.abs(fd - mid_v)) < 0.05


@pytest.mark.parametrize("path,problem", [
    (np.zeros((1, 2)), "K>=2"),
    (np.array([[0.0, np.nan], [1.0, 1.0]]), "non-finite"),
])
def test_bad_paths_raise(path, problem):
    with pytest.raises(TrajectoryError, match=problem):
        _traj(path, np.ones(2), np.ones(2))
