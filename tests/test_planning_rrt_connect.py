"""OMPL RRT-Connect from home to a goal configuration on a small row."""
import numpy as np
import pytest

from harvest.mapping.collision_scene import CollisionScene
from harvest.planning.collision import FclChecker, interpolate_segment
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
