"""OMPL RRT-Connect from home to a goal configuration on a small row."""
import numpy as np
import pytest

from harvest.mapping.collision_scene import CollisionScene
from harvest.planning.collision import CollisionChecker, FclChecker, interpolate_segment
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import find_goal, home_configuration
from harvest.planning.ompl_planners import PlannerConfig, plan_rrt_connect
from harvest.planning.path_metrics import jaic, path_length
from harvest.planning.types import GoalStatus, PlanStatus

from test_planning_scenes import make_row

RAIL = 0.0


@pytest.fixture(scope="module")
def problem():
    arm = build_crops_arm()
    m = make_row(stem_xs=(0.0, 0.2, 0.4), fruit_on=(0, 1, 2))
    checker = FclChecker(arm, CollisionScene(m, exclude_fruit=1), RAIL)
    goal = find_goal(arm, checker, m.fruit_by_instance(1), RAIL, np.random.default_rng(3))
    assert goal.status is GoalStatus.FOUND, goal.reason
    return arm, checker, home_configuration(arm), goal.q


def test_plan_succeeds_and_is_dense_free(problem):
    arm, checker, start, goal = problem
    result = plan_rrt_connect(arm, checker, start, goal, seed=11)
    assert result.status is PlanStatus.SUCCESS, result.reason
    assert result.joint_names == arm.joint_names
    np.testing.assert_array_equal(result.path[0], start)
    np.testing.assert_array_equal(result.path[-1], goal)
    assert np.all(result.path >= arm.lower) and np.all(result.path <= arm.upper)
    for a, b in zip(result.path[:-1], result.path[1:]):
        assert checker.check_batch(interpolate_segment(a, b, 0.01)).all()
    assert result.path_length == pytest.approx(path_length(result.path))
    assert 0.0 < result.jaic <= 1.0 + 1e-12
    assert result.planning_time_s > 0.0 and result.rail_position == RAIL


def test_same_seed_same_path(problem):
    arm, checker, start, goal = problem
    a = plan_rrt_connect(arm, checker, start, goal, seed=5)
    b = plan_rrt_connect(arm, checker, start, goal, seed=5)
    assert a.status is b.status is PlanStatus.SUCCESS
    np.testing.assert_array_equal(a.path, b.path)


def test_colliding_start_is_rejected(problem):
    arm, checker, _, goal = problem
    folded = np.zeros(9)
    folded[4] = np.deg2rad(150.0)
    result = plan_rrt_connect(arm, checker, folded, goal, seed=1, config=PlannerConfig(timeout_s=0.1))
    assert result.status is PlanStatus.INVALID_START
    assert result.path.shape == (0, 9) and "self-collision" in result.reason


def test_jaic_bac_eq5():
    straight = np.array([[0.0, 0.0], [1.0, 1.0]])
    assert jaic(straight) == pytest.approx(1.0)
    detour = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    assert jaic(detour) == pytest.approx(1.0 / 3.0)
    assert path_length(detour) == pytest.approx(3.0)


# --- issue #13: same checking mode, iteration cap, timers and check counts -------------------------------

@pytest.fixture(scope="module")
def blocked():
    """(arm, FCL checker, home, goal) of the shared blocked problem (the straight line collides)."""
    from planning_problems import blocked_problem
    arm, scene, rail, home, goal = blocked_problem()
    return arm, FclChecker(arm, scene, rail), scene, rail, home, goal


class RecordingChecker(CollisionChecker):
    """Delegates to a checker and records the segments it is asked about (the batched motion validator
    asks for segments; OMPL's own validator would only ask for states)."""

    def __init__(self, inner: CollisionChecker, counts: bool = True):
        self.inner = inner
        self.rail_position = inner.rail_position
        self.segments = 0
        if counts:
            self.n_checks = 0

    def is_free(self, q):
        if hasattr(self, "n_checks"):
            self.n_checks += 1
        return self.inner.is_free(q)

    def check(self, q):
        if hasattr(self, "n_checks"):
            self.n_checks += 1
        return self.inner.check(q)

    def segment_free(self, q_a, q_b, resolution=0.01):
        self.segments += 1
        return super().segment_free(q_a, q_b, resolution)


def dense_samples(path: np.ndarray, resolution: float = 0.01) -> int:
    return sum(len(interpolate_segment(a, b, resolution)) for a, b in zip(path[:-1], path[1:]))


def test_new_fields_are_filled_and_consistent(blocked):
    arm, checker, _, _, start, goal = blocked
    n0 = checker.n_checks
    r = plan_rrt_connect(arm, checker, start, goal, seed=11)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.collision_checks == checker.n_checks - n0 > dense_samples(r.path)
    assert 0.0 < r.jaic_raw <= 1.0 + 1e-12 and r.jaic > r.jaic_raw
    assert min(r.solve_time_s, r.smoothing_time_s, r.check_time_s) > 0.0
    assert r.solve_time_s + r.smoothing_time_s + r.check_time_s <= r.planning_time_s
    assert r.epsilon == 0.0
    for a, b in zip(r.path[:-1], r.path[1:]):
        assert checker.check_batch(interpolate_segment(a, b, 0.01)).all()


def test_ompl_edges_go_through_the_batched_segment_check(blocked):
    arm, checker, _, _, start, goal = blocked
    recording = RecordingChecker(checker)
    r = plan_rrt_connect(arm, recording, start, goal, seed=11, config=PlannerConfig(simplify=False))
    assert r.status is PlanStatus.SUCCESS, r.reason
    # Every raw edge was one validator call (plus the misses); the final check adds one per edge.
    assert recording.segments >= 2 * (len(r.path) - 1)
    assert r.collision_checks == recording.n_checks and r.jaic == pytest.approx(r.jaic_raw)


def test_a_checker_without_a_counter_is_counted(blocked):
    arm, checker, _, _, start, goal = blocked
    plain = RecordingChecker(checker, counts=False)
    n0 = checker.n_checks
    r = plan_rrt_connect(arm, plain, start, goal, seed=11)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.collision_checks == checker.n_checks - n0 > 0


def test_the_iteration_cap_holds(blocked):
    arm, checker, _, _, start, goal = blocked
    r = plan_rrt_connect(arm, checker, start, goal, seed=11, config=PlannerConfig(max_iterations=1))
    assert r.status is PlanStatus.TIMEOUT and "iteration cap 1" in r.reason
    with pytest.raises(ValueError, match="max_iterations"):
        PlannerConfig(max_iterations=-1)
    with pytest.raises(ValueError, match="smoother"):
        PlannerConfig(smoother="spline")


def test_ompl_simplifier_still_selectable(blocked):
    arm, checker, _, _, start, goal = blocked
    r = plan_rrt_connect(arm, checker, start, goal, seed=11, config=PlannerConfig(smoother="ompl"))
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert 0.0 < r.jaic_raw and r.smoothing_time_s > 0.0


def test_python_planners_fill_the_same_fields(blocked):
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.tsrrt import plan_tsrrt

    arm, _, scene, rail, start, goal = blocked
    fast = FastChecker(arm, scene, rail)
    r = plan_tsrrt(arm, fast, start, goal, np.random.default_rng(2))
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert r.collision_checks == fast.n_checks > dense_samples(r.path)
    assert 0.0 < r.jaic_raw <= 1.0 + 1e-12
    assert min(r.solve_time_s, r.smoothing_time_s, r.check_time_s) > 0.0
    assert r.solve_time_s + r.smoothing_time_s + r.check_time_s <= r.planning_time_s


def test_iteration_limit_counts_evaluations():
    from harvest.planning.ompl_setup import IterationLimit

    limit = IterationLimit(3)
    assert [limit() for _ in range(5)] == [False, False, False, True, True]
    assert limit.hit and limit.iterations == 3
    unlimited = IterationLimit(0)
    assert not any(unlimited() for _ in range(100)) and unlimited.iterations == 100
    with pytest.raises(ValueError, match="max_iterations"):
        IterationLimit(-1)


def test_a_solve_within_the_cap_reports_its_iterations(blocked):
    import re

    arm, checker, _, _, start, goal = blocked
    r = plan_rrt_connect(arm, checker, start, goal, seed=11, config=PlannerConfig(max_iterations=1500))
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert 1 <= int(re.search(r"solved in (\d+) iterations", r.reason).group(1)) <= 1500


def test_the_final_check_can_run_on_another_checker(blocked):
    from harvest.planning.fast_collision import FastChecker

    arm, fcl, scene, rail, start, goal = blocked
    fast = FastChecker(arm, scene, rail)
    f0 = fcl.n_checks
    r = plan_rrt_connect(arm, fast, start, goal, seed=11, final_checker=fcl)
    assert r.status is PlanStatus.SUCCESS, r.reason
    assert fcl.n_checks - f0 == dense_samples(r.path)          # FCL did the final check, and only that
    assert r.collision_checks == fast.n_checks + dense_samples(r.path)
