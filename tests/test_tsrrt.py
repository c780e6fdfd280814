"""The task-space RRT baseline: plans round the obstacles, deterministic per seed, honest on failure."""
import numpy as np
import pytest

from harvest.planning.collision import FclChecker
from harvest.planning.fast_collision import FastChecker
from harvest.planning.tsrrt import TsrrtConfig, plan_tsrrt
from harvest.planning.types import PlanStatus

from planning_problems import blocked_problem


@pytest.fixture(scope="module")
def problem():
    return blocked_problem()


def test_plans_a_collision_free_path_round_the_obstacles(problem):
    arm, scene, rail, home, q_goal = problem
    res = plan_tsrrt(arm, FastChecker(arm, scene, rail), home, q_goal, np.random.default_rng(3), TsrrtConfig(timeout_s=10.0))
    assert res.status is PlanStatus.SUCCESS, res.reason
    np.testing.assert_array_equal(res.path[0], home)
    np.testing.assert_array_equal(res.path[-1], q_goal)
    assert FclChecker(arm, scene, rail).path_free(res.path, 0.01)      # the reference agrees
    assert 0 < res.jaic <= 1.0 and "tree nodes" in res.reason


def test_same_seed_same_path(problem):
    arm, scene, rail, home, q_goal = problem
    cfg = TsrrtConfig(timeout_s=10.0)
    a = plan_tsrrt(arm, FastChecker(arm, scene, rail), home, q_goal, np.random.default_rng(8), cfg)
    b = plan_tsrrt(arm, FastChecker(arm, scene, rail), home, q_goal, np.random.default_rng(8), cfg)
    assert a.status is b.status is PlanStatus.SUCCESS
    np.testing.assert_array_equal(a.path, b.path)


def test_time_out_and_bad_input_are_reported(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    res = plan_tsrrt(arm, fast, home, q_goal, np.random.default_rng(0), TsrrtConfig(timeout_s=0.01, range_m=1e-4))
    assert res.status is PlanStatus.TIMEOUT and len(res.path) == 0 and "TSRRT found no path" in res.reason
    assert plan_tsrrt(arm, fast, home, arm.upper + 1.0, np.random.default_rng(0)).status is PlanStatus.NO_GOAL
    with pytest.raises(ValueError, match="shape"):
        plan_tsrrt(arm, fast, home[:3], q_goal, np.random.default_rng(0))
    with pytest.raises(ValueError, match="goal_bias"):
        TsrrtConfig(goal_bias=2.0)
