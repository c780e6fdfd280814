"""The region-guided planner (Chen 2023): grid decomposition, exploration orders, obstacle regions from the
map, Algorithm 2's pose samples, the ablation, and planning."""
import numpy as np
import pytest

from harvest.planning.chain import chain_of, fk_batch
from harvest.planning.collision import CollisionChecker, FclChecker
from harvest.planning.fast_collision import FastChecker
from harvest.planning.path_metrics import tcp_path_length
from harvest.planning.region_guided import (
    RegionGuidedConfig,
    WorkspaceGrid,
    _drop_collinear,
    _edge_free,
    _free_steps,
    plan_region_guided,
    region_guided_search,
)
from harvest.planning.types import PlanStatus
from harvest.planning.workspace_regions import obstacle_shares, scene_cylinders

from planning_problems import blocked_problem


def test_grid_locates_points_and_knows_neighbours():
    grid = WorkspaceGrid(np.zeros(3), np.ones(3), 4)
    assert grid.n == 64
    r = grid.locate(np.array([[0.1, 0.1, 0.1], [0.9, 0.1, 0.6], [1.5, 0.5, 0.5]]))
    assert r[0] == 0 and r[2] == -1
    assert grid.ijk(int(r[1])) == (3, 0, 2)
    lo, hi = grid.box(int(r[1]))
    np.testing.assert_allclose(lo, [0.75, 0.0, 0.5])
    np.testing.assert_allclose(hi, [1.0, 0.25, 0.75])
    los, his = grid.boxes()
    np.testing.assert_allclose(los[int(r[1])], lo)
    np.testing.assert_allclose(his[int(r[1])], hi)
    assert sorted(grid.neighbours(0)) == [1, 4, 16]
    assert len(grid.neighbours(int(grid.locate(np.array([[0.4, 0.4, 0.4]]))[0]))) == 6
    one = WorkspaceGrid(np.zeros(3), np.ones(3), 1)               # the ablation: one region, the box
    assert one.n == 1 and one.locate(np.array([[0.5, 0.5, 0.5]]))[0] == 0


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


def test_random_orders_vary_connect_start_to_goal_and_never_enter_an_obstacle_region():
    grid = WorkspaceGrid(np.zeros(3), np.ones(3), 4)
    start, goal = 0, grid.n - 1
    blocked = np.zeros(grid.n, bool)
    blocked[np.random.default_rng(1).choice(np.arange(1, grid.n - 1), 12, replace=False)] = True
    rng = np.random.default_rng(2)
    orders = [grid.random_order(start, goal, blocked, rng) for _ in range(30)]
    assert len({tuple(o) for o in orders}) > 5                                   # random (Alg. 1 line 6)
    for o in orders:
        assert o[0] == start and o[-1] == goal and not blocked[o].any()
        assert all(b in grid.neighbours(a) for a, b in zip(o, o[1:]))           # a chain of adjacent regions


@pytest.fixture(scope="module")
def problem():
    return blocked_problem()


def test_obstacle_shares_agree_with_the_scene_on_the_same_lattice(problem):
    """The fast per-row lattice count against the reference: ``CollisionScene.contains`` on every point."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    stems = scene.cylinders().centre
    centre = stems[np.argmin(np.linalg.norm(stems - stems.mean(axis=0), axis=1))]
    grid = WorkspaceGrid(centre - 0.3, centre + 0.3, 3)
    m = 4
    share = obstacle_shares(grid, scene_cylinders(fast), m)
    axes = [grid.lower[d] + (np.arange(3 * m) + 0.5) * grid.cell[d] / m for d in range(3)]
    pts = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    ref = scene.contains(pts).reshape(3, m, 3, m, 3, m).mean(axis=(1, 3, 5)).reshape(-1)
    np.testing.assert_allclose(share, ref)
    assert ref.max() > 0                                                         # the lattice meets the row
    # A scene-less checker has no obstacle regions.
    assert obstacle_shares(grid, None, m).max() == 0


def test_guided_vertices_lie_in_their_selected_region_and_reach_their_pose(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    chain = chain_of(arm)
    cfg = RegionGuidedConfig()
    guided, inside, reached = 0, 0, 0
    for seed in range(3):
        s = region_guided_search(arm, chain, fast, home, q_goal, np.random.default_rng(seed), cfg)
        assert s.path is not None
        g = s.sampled >= 0
        tcp = fk_batch(chain, s.q[g], fast.world_T_base)[:, :3, 3]             # the vertices' own FK
        guided += int(g.sum())
        inside += int(np.sum(s.grid.locate(tcp) == s.sampled[g]))
        reached += int(np.sum(np.linalg.norm(tcp - s.tcp[g], axis=1) <= cfg.ik_tolerance_m))
        assert fast.check_batch(s.q).all()                                      # every vertex valid
    assert guided >= 5
    assert inside >= 0.9 * guided                                                # issue #13: >= 90 %
    assert reached == guided                                                     # IK converged to the sample


def test_orders_never_enter_an_obstacle_region(problem):
    """With the paper's strict reading (any obstacle volume makes an obstacle region), regions are blocked,
    and no exploration order, weighted or random, enters one."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    cfg = RegionGuidedConfig(obstacle_share=1e-3, p1=0.5, max_iterations=400)
    s = region_guided_search(arm, chain_of(arm), fast, home, q_goal, np.random.default_rng(4), cfg)
    assert s.blocked.sum() >= 3 and not s.stats["obstacle_regions_dropped"]
    assert s.orders
    for order in s.orders:
        assert not s.blocked[order].any()
    assert not s.blocked[s.sampled[s.sampled >= 0]].any()                       # nor samples in them


def test_ablation_samples_the_whole_box_where_the_guided_planner_follows_its_order(problem):
    """Paired seeds: the guided planner's samples lie in the regions of its orders; the ablation
    (granularity 1) spreads them over the box, so far fewer fall in those regions (a sign test over the
    pairs)."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    chain = chain_of(arm)
    cfg = RegionGuidedConfig(max_iterations=200, timeout_s=5.0)
    wins = 0
    pairs = 5
    for seed in range(pairs):
        g = region_guided_search(arm, chain, fast, home, q_goal, np.random.default_rng(seed), cfg)
        a = region_guided_search(arm, chain, fast, home, q_goal, np.random.default_rng(seed),
                                 RegionGuidedConfig(granularity=1, max_iterations=200, timeout_s=5.0))
        lanes = np.unique(np.concatenate(g.orders)) if g.orders else np.zeros(0, int)
        share_g = np.mean(np.isin(g.grid.locate(g.tcp[g.sampled >= 0]), lanes))
        ablation_tcp = a.tcp[a.sampled >= 0]
        share_a = np.mean(np.isin(g.grid.locate(ablation_tcp), lanes)) if len(ablation_tcp) else 0.0
        assert share_g == 1.0
        wins += share_g > share_a
        assert a.grid.n == 1 and not a.blocked.any()
    assert wins == pairs                      # one-sided sign test: p = 0.5 ** 5 ≈ 0.03


def test_plans_a_collision_free_path_round_the_obstacles(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    res = plan_region_guided(arm, fast, home, q_goal, np.random.default_rng(3), RegionGuidedConfig(timeout_s=5.0))
    assert res.status is PlanStatus.SUCCESS, res.reason
    np.testing.assert_array_equal(res.path[0], home)
    np.testing.assert_array_equal(res.path[-1], q_goal)
    assert FclChecker(arm, scene, rail).path_free(res.path, 0.01)      # the reference agrees
    assert 0 < res.jaic <= 1.0 and res.path_length > 0 and res.jaic_raw > 0
    assert res.collision_checks > 0 and res.solve_time_s > 0
    assert tcp_path_length(arm, res.path) > 0
    ablation = plan_region_guided(arm, fast, home, q_goal, np.random.default_rng(3),
                                  RegionGuidedConfig(granularity=1, timeout_s=5.0))
    assert ablation.status is PlanStatus.SUCCESS, ablation.reason
    assert FclChecker(arm, scene, rail).path_free(ablation.path, 0.01)


def test_line_2_roadmap_starts_from_q_start_alone(problem):
    """``roots="start"``: Alg. 1 line 2's roadmap holds q_start alone; q_goal joins only through a free
    connection, after vertices sampled by Algorithm 2."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    s = region_guided_search(arm, chain_of(arm), fast, home, q_goal, np.random.default_rng(0),
                             RegionGuidedConfig(roots="start", max_iterations=120))
    np.testing.assert_array_equal(s.q[0], home)
    at_goal = np.flatnonzero(np.all(s.q == q_goal, axis=1))
    assert len(at_goal) <= 1 and (len(at_goal) == 0 or at_goal[0] > 1)
    assert (s.path is not None) == (len(at_goal) == 1)
    default = region_guided_search(arm, chain_of(arm), fast, home, q_goal, np.random.default_rng(0),
                                   RegionGuidedConfig(max_iterations=120))
    np.testing.assert_array_equal(default.q[1], q_goal)                         # the default's second root


def test_unguided_share_is_drawn_per_sample(problem):
    """``uniform_fraction`` is the share of samples, not of batches: with a roadmap that can never reach
    q_goal (q_start alone, no connect, a goal radius no vertex meets) every sample of the budget is drawn,
    and about half are unguided at 0.5 (one draw per batch of 8 gave 0.5 / (0.5 + 0.5 · 8) ≈ 11 %)."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    cfg = RegionGuidedConfig(roots="start", bridge_step=0.0, goal_radius=1e-9, uniform_fraction=0.5,
                             max_iterations=400)
    s = region_guided_search(arm, chain_of(arm), fast, home, q_goal, np.random.default_rng(2), cfg)
    assert s.path is None and s.stats["samples"] == 400
    assert 0.4 <= s.stats["uniform"] / s.stats["samples"] <= 0.6                 # binomial sd 0.025
    none = region_guided_search(arm, chain_of(arm), fast, home, q_goal, np.random.default_rng(2),
                                RegionGuidedConfig(roots="start", bridge_step=0.0, goal_radius=1e-9,
                                                   uniform_fraction=0.0, max_iterations=100))
    assert none.stats["uniform"] == 0 and np.all(none.sampled != -3)


def test_far_solutions_extend_alpha_max_towards_them(problem):
    """With a small α_max most nearest IK solutions are too far: ``far_extend`` keeps a valid step of exactly
    α_max from q_nearest towards each (kind −4), without it they add nothing."""
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    chain = chain_of(arm)
    base = dict(alpha_max=0.3, bridge_step=0.0, max_iterations=150)
    on = region_guided_search(arm, chain, fast, home, q_goal, np.random.default_rng(1),
                              RegionGuidedConfig(far_extend=True, **base))
    off = region_guided_search(arm, chain, fast, home, q_goal, np.random.default_rng(1),
                               RegionGuidedConfig(far_extend=False, **base))
    far = np.flatnonzero(on.sampled == -4)
    assert on.stats["too_far"] > 0 and len(far) == on.stats["far_extended"] > 0
    assert off.stats["too_far"] > 0 and off.stats["far_extended"] == 0 and not np.any(off.sampled == -4)
    assert fast.check_batch(on.q[far]).all()
    for v in far:                                     # a step of α_max from an earlier vertex (its q_nearest)
        d = np.linalg.norm(on.q[:v] - on.q[v], axis=1)
        assert np.any(np.abs(d - 0.3) < 1e-9)
    tcp = fk_batch(chain, on.q[far], fast.world_T_base)[:, :3, 3]
    np.testing.assert_allclose(on.tcp[far], tcp, atol=1e-9)                     # its own tool point


def test_connect_steps_are_checked_in_chunks_with_the_step_by_step_answer(problem):
    arm, scene, rail, home, q_goal = problem
    fast = FastChecker(arm, scene, rail)
    rng = np.random.default_rng(0)
    counts = []
    for _ in range(12):
        target = rng.uniform(arm.lower, arm.upper)
        steps = int(rng.integers(1, 20))
        ends = home + (target - home) * (np.arange(steps + 1) / steps)[:, None]
        ref = next((k for k in range(steps) if not _edge_free(fast, ends[k], ends[k + 1], 0.01)), steps)
        assert _free_steps(fast, home, target, steps, 0.01) == ref
        counts.append(ref / steps)
    assert min(counts) < 1.0 and max(counts) > 0.0                              # blocked and free steps met


class _ThinWall(CollisionChecker):
    """A 2-joint world with one thin wall across joint 0 (a band narrower than the check resolution)."""

    rail_position = 0.0

    def __init__(self, lo: float, hi: float):
        self.lo, self.hi = lo, hi

    def is_free(self, q):
        return not self.lo <= q[0] <= self.hi

    def check(self, q):
        raise NotImplementedError


def test_collinear_steps_merge_only_where_the_merged_segment_is_free():
    """Three steps of 0.1 along joint 0, checked at 0.04 (samples at 1/30, 2/30, … of 0.1), step over a wall
    at 0.0375 that the merged segment's samples (every 0.0375) hit: the steps stay. Without the wall they
    merge into one segment."""
    path = np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0], [0.3, 0.0], [0.3, 0.1]])
    wall = _ThinWall(0.0370, 0.0380)
    assert all(_edge_free(wall, a, b, 0.04) for a, b in zip(path, path[1:]))      # each step is free
    assert not _edge_free(wall, path[0], path[3], 0.04)
    np.testing.assert_array_equal(_drop_collinear(path, wall, 0.04), path)
    np.testing.assert_array_equal(_drop_collinear(path, _ThinWall(5.0, 6.0), 0.04), path[[0, 3, 4]])


def test_plans_with_the_fcl_checker_too(problem):
    """The reference checker has a scene but no fast arrays: obstacle regions come from its scene."""
    arm, scene, rail, home, q_goal = problem
    fcl = FclChecker(arm, scene, rail)
    s = region_guided_search(arm, chain_of(arm), fcl, home, q_goal, np.random.default_rng(1),
                             RegionGuidedConfig(max_iterations=300, timeout_s=10.0))
    assert s.path is not None
    assert fcl.path_free(s.path, 0.01)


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
    assert RegionGuidedConfig(granularity=1).granularity == 1                  # the ablation is allowed
    with pytest.raises(ValueError, match="granularity"):
        RegionGuidedConfig(granularity=0)
    with pytest.raises(ValueError, match="granularity"):
        RegionGuidedConfig(granularity=13)
    with pytest.raises(ValueError, match="p1"):
        RegionGuidedConfig(p1=1.5)
    with pytest.raises(ValueError, match="orientation"):
        RegionGuidedConfig(orientation="euler")
    with pytest.raises(ValueError, match="roots"):
        RegionGuidedConfig(roots="goal")
    with pytest.raises(ValueError, match="alpha_min"):
        RegionGuidedConfig(alpha_min=3.0, alpha_max=2.0)
    with pytest.raises(ValueError, match="smoother"):
        RegionGuidedConfig(smoother="spline")
