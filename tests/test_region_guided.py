"""The region-guided planner (Chen 2023): grid decomposition, exploration order, and planning."""
import numpy as np
import pytest

from harvest.planning.collision import FclChecker
from harvest.planning.fast_collision import FastChecker
from harvest.planning.path_metrics import tcp_path_length
from harvest.planning.region_guided import RegionGuidedConfig, WorkspaceGrid, plan_region_guided
from harvest.planning.types import PlanStatus

from planning_problems import blocked_problem


def test_grid_locates_points_and_knows_neighbours():
    grid = WorkspaceGrid(np.zeros(3), np.ones(3), 4)
    assert grid.n == 64
    r = grid.locate(np.array([[0.1, 0.1, 0.1], [0.9, 0.1, 0.6], [1.5, 0.5, 0.5]]))
    assert r[0] == 0 and r[2] == -1
    assert grid.ijk(int(r[1])) == (3, 0, 2)
    lo, hi = grid.box(int(r[1]))
    np.testing.assert_allclose(lo, [0.75, 0.0, 0.5]) and np.testing.assert_allclose(hi, [1.0, 0.25, 0.75])
    assert sorted(grid.neighbours(0)) == [1, 4, 16]
    assert len(grid.neighbours(int(grid.locate(np.array([[0.4, 0.4, 0.4]]))[0]))) == 6


def test_exploration_order_is_shortest_and_goes_round_blocked_and_costly_regions():
    grid = WorkspaceGrid(np.zeros(3), np.array([1.0, 1.0, 0.25]), 4)   # 4×4 in x, y; z has 4 thin layers
    start, goal = 0, int(grid.locate(np.array([[0.9, 0.1, 0.01]]))[0])
    w = np.ones(grid.n)
    blocked = np.zeros(grid.n, bool)
    order = grid.shortest_order(start, goal, w, blocked)
    assert order[0] == start and order[-1] == goal and len(order) == 4          # straight along x
    wall = grid.locate(np.array([[0.4, 0.1, z] for z in (0.01, 0.1, 0.15, 0.22)]))
    blocked[wall] = True
    around = grid.shortest_order(start, goal, w, blocked)
    assert not set(around) & set(wall.tolist()) and len(around) > 4
    w2 = np.ones(grid.n)
    w2[wall] = 50.0                                                              # costly, not blocked
    assert not set(grid.shortest_order(start, goal, w2, np.zeros(grid.n, bool))) & set(wall.tolist())
    everything = np.ones(grid.n, bool)
    assert grid.shortest_order(start, goal, w, everything) == []


@pytest.fixture(scope="module")
def problem():
    return blocked_problem()


def test_plans_a_collision_free_path_round_the_obstacles(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    res = plan_region_guided(arm, fast, home, q_goal, np.random.default_rng(3), RegionGuidedConfig(timeout_s=5.0))
    assert res.status is PlanStatus.SUCCESS, res.reason
    np.testing.assert_array_equal(res.path[0], home)
    np.testing.assert_array_equal(res.path[-1], q_goal)
    assert FclChecker(arm, scene, rail).path_free(res.path, 0.01)      # the reference agrees
    assert 0 < res.jaic <= 1.0 and res.path_length > 0
    assert tcp_path_length(arm, res.path) > 0


def test_same_seed_same_path(problem):
    arm, scene, rail, home, q_goal = problem
    cfg = RegionGuidedConfig(timeout_s=10.0)
    a = plan_region_guided(arm, FastChecker(arm, scene, rail), home, q_goal, np.random.default_rng(5), cfg)
    b = plan_region_guided(arm, FastChecker(arm, scene, rail), home, q_goal, np.random.default_rng(5), cfg)
    assert a.status is b.status is PlanStatus.SUCCESS
    np.testing.assert_array_equal(a.path, b.path)


def test_invalid_start_and_bad_config_are_reported(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    res = plan_region_guided(arm, fast, q_goal * 0 + arm.upper + 1.0, q_goal, np.random.default_rng(0))
    assert res.status is PlanStatus.INVALID_START and len(res.path) == 0
    with pytest.raises(ValueError, match="granularity"):
        RegionGuidedConfig(granularity=1)
    with pytest.raises(ValueError, match="p1"):
        RegionGuidedConfig(p1=1.5)
