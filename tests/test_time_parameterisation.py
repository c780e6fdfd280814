"""Time parameterisation within the joint limits: toppra through the waypoints, the trapezoid on them."""
import numpy as np
import pytest

from harvest.control.time_parameterisation import TimeParameterisationConfig, TrajectoryError, time_parameterise
from harvest.core.header import Header

TOPPRA = TimeParameterisationConfig()
TRAPEZOID = TimeParameterisationConfig(method="trapezoid")


def _traj(path, vmax, amax, config=TOPPRA):
    names = tuple(f"j{i}" for i in range(path.shape[1]))
    return time_parameterise(path, names, vmax, amax, Header(0, "base"), config)


def _segment_distance(q, path):
    d = []
    for a, b in zip(path[:-1], path[1:]):
        s = np.clip((q - a) @ (b - a) / np.dot(b - a, b - a), 0, 1)
        d.append(np.linalg.norm(a + s[:, None] * (b - a) - q, axis=1))
    return np.min(d, axis=0)


@pytest.mark.parametrize("config", [TOPPRA, TRAPEZOID], ids=["toppra", "trapezoid"])
def test_within_the_limits_from_rest_to_rest(rng, config):
    """Every sample, and every velocity and acceleration the samples imply, within the limits."""
    vmax, amax = np.array([1.0, 0.5, 2.0, 1.0]), np.array([2.0, 1.0, 3.0, 0.5])
    for _ in range(5):
        path = rng.uniform(-1.5, 1.5, size=(6, 4))
        tr = _traj(path, vmax, amax, config)
        assert np.all(np.abs(tr.qd) <= vmax * (1 + 1e-9)) and np.all(np.abs(tr.qdd) <= amax * (1 + 1e-9))
        dt = np.diff(tr.times)
        v = np.diff(tr.q, axis=0) / dt[:, None]
        assert np.all(np.abs(v) <= vmax * (1 + 1e-6))
        a = np.diff(v, axis=0) / (0.5 * (dt[:-1] + dt[1:]))[:, None]
        assert np.all(np.abs(a) <= amax * (1 + 1e-6))
        np.testing.assert_array_equal(tr.q[0], path[0])
        np.testing.assert_array_equal(tr.q[-1], path[-1])
        assert np.all(tr.qd[0] == 0) and np.all(tr.qd[-1] == 0)


def test_trapezoid_stays_exactly_on_the_segments_and_visits_every_waypoint(rng):
    path = rng.uniform(-1, 1, size=(4, 3))
    tr = _traj(path, np.ones(3), np.ones(3), TRAPEZOID)
    assert np.max(_segment_distance(tr.q, path)) < 1e-9
    for w in path:
        assert np.min(np.max(np.abs(tr.q - w), axis=1)) < 1e-9


def test_toppra_rounds_corners_within_its_waypoint_spacing_and_flows_through(rng):
    """The spline leaves the segments by a fraction of the resampling step, passes near every waypoint
    without stopping there, and on a path with a gentle corner it is faster than stopping at it."""
    path = np.array([[0.0, 0.0, 0.0], [1.0, 0.2, 0.0], [2.0, 0.2, 0.3]])
    for spacing in (0.1, 0.2, 0.4):
        tr = _traj(path, np.ones(3), np.ones(3) * 2, TimeParameterisationConfig(waypoint_spacing=spacing))
        assert np.max(_segment_distance(tr.q, path)) < spacing / 2
        corner = int(np.argmin(np.linalg.norm(tr.q - path[1], axis=1)))
        assert np.linalg.norm(tr.qd[corner]) > 0.3                    # it does not stop at the waypoint
    stop = _traj(path, np.ones(3), np.ones(3) * 2, TRAPEZOID)
    flow = _traj(path, np.ones(3), np.ones(3) * 2, TimeParameterisationConfig(waypoint_spacing=0.4))
    assert flow.duration_s < 0.95 * stop.duration_s


def test_velocity_is_consistent_with_positions(rng):
    path = rng.uniform(-1, 1, size=(3, 2))
    for config in (TOPPRA, TRAPEZOID):
        tr = _traj(path, np.ones(2), np.ones(2) * 2, config)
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


def test_bad_limits_and_config_raise():
    with pytest.raises(TrajectoryError, match="limits"):
        _traj(np.zeros((2, 2)) + [[0, 0], [1, 1]], np.array([1.0, 0.0]), np.ones(2))
    with pytest.raises(ValueError, match="method"):
        TimeParameterisationConfig(method="spline")


def test_a_path_that_does_not_move_is_a_valid_standstill():
    tr = _traj(np.array([[0.5, 0.5], [0.5, 0.5]]), np.ones(2), np.ones(2))
    assert len(tr.times) >= 2 and np.allclose(tr.q, 0.5) and np.allclose(tr.qd, 0)
