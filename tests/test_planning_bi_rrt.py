"""Bac 2015's bi-RRT (planning/bi_rrt.py): the ε cascade, the iteration cap, and the PlanResult 1.1 fields."""
import numpy as np
import pytest

from harvest.planning.bi_rrt import BiRrtConfig, plan_bi_rrt, range_of_epsilon
from harvest.planning.collision import CollisionChecker, FclChecker, interpolate_segment
from harvest.planning.path_metrics import jaic
from harvest.planning.types import PlanStatus

from planning_problems import blocked_problem


@pytest.fixture(scope="module")
def problem():
    """(arm, FCL checker, home, goal) of the shared blocked problem (the straight line collides)."""
    arm, scene, rail, home, goal = blocked_problem()
    return arm, FclChecker(arm, scene, rail), home, goal


class RejectFirst(CollisionChecker):
    """Wraps a checker and reports the first ``n`` configurations it is asked about as colliding: as the
    final checker, it makes the first stage's smoothed path fail its dense check."""

    def __init__(self, inner: CollisionChecker, n: int = 1):
        self.inner, self.left = inner, n
        self.rail_position = inner.rail_position
        self.n_checks = 0

    def is_free(self, q):
        self.n_checks += 1
        if self.left > 0:
            self.left -= 1
            return False
        return self.inner.is_free(q)

    def check(self, q):
        return self.inner.check(q)


def test_coarse_stage_succeeds_with_the_fields_filled(problem):
    arm, checker, start, goal = problem
    n0 = checker.n_checks
    r = plan_bi_rrt(arm, checker, start, goal, seed=3)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.epsilon == 0.07 and "ε 0.07" in r.reason and "ε 0.05" not in r.reason
    np.testing.assert_array_equal(r.path[0], start)
    np.testing.assert_array_equal(r.path[-1], goal)
    for a, b in zip(r.path[:-1], r.path[1:]):
        assert all(checker.is_free(q) for q in interpolate_segment(a, b, 0.01))
    assert r.collision_checks == checker.n_checks - n0 - sum(len(interpolate_segment(a, b, 0.01))
                                                             for a, b in zip(r.path[:-1], r.path[1:]))
    assert r.collision_checks > 0
    assert 0.0 < r.jaic_raw <= 1.0 + 1e-12 and r.jaic == pytest.approx(jaic(r.path))
    assert min(r.solve_time_s, r.smoothing_time_s, r.check_time_s) > 0.0
    assert r.solve_time_s + r.smoothing_time_s + r.check_time_s <= r.planning_time_s


def test_same_seed_same_path(problem):
    arm, checker, start, goal = problem
    a = plan_bi_rrt(arm, checker, start, goal, seed=9)
    b = plan_bi_rrt(arm, checker, start, goal, seed=9)
    np.testing.assert_array_equal(a.path, b.path)
    assert a.epsilon == b.epsilon


def test_a_smoothed_path_that_fails_the_dense_check_falls_to_a_finer_epsilon(problem):
    arm, checker, start, goal = problem
    final = RejectFirst(checker)
    n0 = checker.n_checks
    r = plan_bi_rrt(arm, checker, start, goal, seed=3, final_checker=final)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.epsilon == 0.05
    assert "ε 0.07" in r.reason and "collided in the dense check" in r.reason and "ε 0.05" in r.reason
    assert r.collision_checks == (checker.n_checks - n0) + final.n_checks
    always = RejectFirst(checker, n=10**9)
    r = plan_bi_rrt(arm, checker, start, goal, seed=3, final_checker=always)
    assert r.status is PlanStatus.INVALID_PATH and r.epsilon == 0.0 and r.path.shape == (0, arm.nq)
    assert r.reason.count("collided in the dense check") == 3 and r.jaic_raw > 0.0


def test_the_iteration_cap_holds_and_every_stage_is_reported(problem):
    arm, checker, start, goal = problem
    r = plan_bi_rrt(arm, checker, start, goal, seed=3, config=BiRrtConfig(max_iterations=1))
    assert r.status is PlanStatus.TIMEOUT and r.epsilon == 0.0
    assert all(f"ε {e:g}" in r.reason for e in (0.07, 0.05, 0.03)), r.reason
    assert r.reason.count("iteration cap 1") == 3
    assert r.solve_time_s > 0.0 and r.smoothing_time_s == 0.0 and r.jaic_raw == 0.0


def test_a_finer_epsilon_where_the_coarse_one_cannot(problem):
    """A cascade whose first ε is too coarse to reach within the cap: its range is so short that a tree
    cannot connect in three iterations, the next ε can (straight-line range)."""
    arm, checker, start, goal = problem
    cfg = BiRrtConfig(resolutions=(0.001, 1.0), max_iterations=40)
    r = plan_bi_rrt(arm, checker, start, goal, seed=4, config=cfg)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.epsilon == 1.0 and "ε 0.001" in r.reason and "iteration cap 40" in r.reason


def test_epsilon_is_a_step_in_the_normalised_joint_space(problem):
    arm = problem[0]
    rms_range = float(np.sqrt(np.mean((arm.upper - arm.lower) ** 2)))
    assert range_of_epsilon(arm, 0.07) == pytest.approx(0.07 * rms_range)
    assert range_of_epsilon(arm, 0.03) < range_of_epsilon(arm, 0.05) < range_of_epsilon(arm, 0.07)


@pytest.mark.parametrize("bad", [dict(resolutions=()), dict(resolutions=(0.07, -0.1)), dict(max_iterations=0),
                                 dict(smoother="spline"), dict(stage_timeout_s=0.0)])
def test_config_refuses_bad_values(bad):
    with pytest.raises(ValueError, match=next(iter(bad))):
        BiRrtConfig(**bad)
