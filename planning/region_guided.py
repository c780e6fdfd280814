"""The region-guided planner of Chen et al. 2023 (Algorithms 1 and 2), as an OMPL planner.

Algorithm 1: the workspace box round the start and goal tool positions (world frame) is cut into a
uniform grid of regions (§2.1, :mod:`harvest.planning.workspace_regions`); regions the map's obstacles
fill are obstacle regions, never entered; FREEVOL gives the first weights. Each round draws an expected
exploration order R_start..R_goal: with probability p1 a random one (line 6), else Dijkstra over weights
updated from FREEVOL, COV, CONN and SEL (lines 8–9). Then up to n_max samples of Algorithm 2 are added
to the roadmap (line 13) until q_goal and q_start share a component (line 14); when a sample adds neither
coverage nor connectivity (line 17) the round ends with probability p2 (line 19) and the region where
the search is stuck (the lead region) is weighted up (configuration-space feedback, §2.2.2).

Algorithm 2 (workspace-guided sampling): a position uniform in the lead region and an orientation from
the harvest-constrained set (approach axis horizontal at an azimuth in Bac 2015 §2.3.2's −60..60°,
widened to the goal's; tool upright as in :mod:`harvest.planning.harvest_pose`) or uniform on SO(3); IK
of that pose (:func:`harvest.planning.ik.ik_batch`, converged within ``ik_tolerance_m`` and
``ik_tolerance_rad``) from the roadmap vertex nearest in the workspace (FindNearestInW) and random seeds;
the distinct converged collision-free solutions; the one nearest in joint space to q_nearest
(FindNearestInQ), rejected when closer than α_min (line 15) or farther than α_max (§2.2.1's maximum
joint change). RM.update joins it to q_nearest and the nearest vertices of other components, each edge
checked at the final check's resolution. The vertex lies in the sampled region (up to the IK tolerance).

Departures from the paper, each for a reason:

* Values: Chen 2023 gives none for p1, p2, c1, c2, n_max, α, the weight formula, the lead region or the
  obstacle threshold; ours are on :class:`RegionGuidedConfig` (ASSUMPTION), tuned on
  ``harvest.experiments.problems.problems(seed, 20)`` for seeds 0–2 only.
* Roots (``roots="start_goal"``): the roadmap holds q_start and q_goal from the start and grows from
  both, where Alg. 1 line 2 initialises it with q_start alone. With q_start alone (``roots="start"``, kept
  for comparison; q_goal then joins through RM.ispath's edge or the bridge below) the tree reaches the
  goal's tool position on another arm shape of the redundant 9-DOF arm (4–6 rad from q_goal in joint
  space at 4 cm from its tool point): 32 % success on 20 problems × 2 seeds (seed 0) against 100 % with
  both roots, and the ablation with q_start alone does better (92 %) than the guided planner, whose
  samples crowd the goal's region. Chen's 6-DOF arm has finitely many IK branches, so growth by nearest
  solutions stays on the goal's.
* Bridge (``bridge_step``): after each new vertex, RRT-Connect's greedy connect steps (``bridge_step``
  rad) from it towards the nearest vertex of the other root's tree (towards q_goal with
  ``roots="start"``), keeping each free step. Chen names no local planner for RM.update; the two trees
  meet in the workspace on different arm shapes, and RM.update's straight edges alone rarely join them
  (20 % success without it, ``bridge_step=0``). The steps of one connect are checked in chunks of 1, 2,
  4, … steps, one batched call each (the same configurations as step by step, the same result, fewer
  calls on long connects); ``edges_tried`` counts a connect as one.
* Unguided samples (``uniform_fraction`` = 0.1 of them): a uniform random configuration and an RRT
  extension of at most ``uniform_step`` towards it from the nearest vertex of one tree, then the greedy
  connect. Where the workspace guidance leads into a dead end (an arm shape no pose sample of the lead
  region reaches), these keep the search going as RRT-Connect's would. Measured on perturbed rows
  (``bench planners``' instances, tuning seeds 11 and 12, 81 plannings): success 91.7 → 94.4 % on seed 11,
  equal to RRT-Connect's there (the one instance both fail is the same), 100 % either way on seed 12; p95
  0.55 → 0.42 s and 0.065 → 0.054 s; 0.25 did worse (p95 2 s). Those figures were measured while one
  draw per batch replaced the whole batch of ``batch`` = 8 samples by one uniform sample, an effective
  share of 0.1 / (0.1 + 0.9 · 8) ≈ 1.4 %; the share is now drawn per sample (issue #13). On seed 4242's
  slow instances (row problem 6 repeat 2, 7/0, 2/2) samples to a path 1607 → 110, 1912 → 119, 836 → 31
  (RRT-Connect: 11, 284 and ~60 iterations); with the far extension below, 11 hard instances × 6 planner
  seeds (seeds 4242 and 11): 0.05, 0.1 and 0.2 solve 51, 52 and 48 of 66 within 2 s.
* Far extension (``far_extend``): when FindNearestInQ's nearest solution lies farther than α_max from
  q_nearest, §2.2.1 drops the sample; we keep an RRT step of α_max from q_nearest towards it (a vertex of
  kind −4, not a guided vertex: it need not lie in the sampled region), then the greedy connect. Why: the
  goal sits among stems and fruit, and the pose samples of its tree (a random harvest azimuth in a region
  ~0.3 m across) need a large joint change from q_goal: on seed 11 row problem 4 repeat 1, of 1352
  samples of the goal's tree 407 had a valid solution and 373 of those were too far, so after 3000
  samples the goal's tree held 26 vertices and the start's 9018. With the extension, the 11 hard
  instances above: 39 → 52 of 66 solved within 2 s (seed 11 problem 4: 3 → 14 of 18); α_max 4 without
  it: 47; with it, α_max 3: 49, α_max 1: 45.
* Known limit, measured, not fixed: seed 4242 row problem 19 (repeats 0 and 1) has its goal in a pocket
  of the configuration space (the arm folded, links 5 and 8 near contact, joint 7 at its lower limit):
  of straight edges from q_goal, 11 % of those 0.2 rad long are free and none of those 0.4 rad long; no
  pose sample near the goal leaves it, and the trees join only when a vertex happens to see q_goal along
  a free line. RRT-Connect needs 8 300–21 600 iterations there (4 of 6 seeds within 10 s); this planner
  solves 2 of 12 (6 seeds each) within 3000 samples and 2 s. Tried without gain: the connect growing the
  other tree (as RRT-Connect's CONNECT does; 175 against 177 of 180 solved on seeds 4242, 11, 12), a
  connect from both trees, connect steps of 0.05, 0.1, 1 or 3 rad, an RRT step halved down to 0.06 rad
  when blocked, and an unguided share that grows while rounds stall (×1.5 per stalled round, to 0.5).
* IK is numerical (damped least squares from seeds), not analytic: the 9-DOF arm has a continuum of
  solutions per pose, so "all solutions" means the distinct ones the seeds converge to (``distinct``).
  The random seeds are valid FREEVOL configurations whose tool point lies in the sampled region (uniform
  ones where it has none): still random over every solution branch, as the completeness argument
  (Appendix A) needs, and they converge more often than uniform seeds.
* Obstacle regions: the paper leaves out "the region where the obstacles are located"; in a crop row
  every region holds a stem or a wire, so a region is an obstacle region when obstacles fill at least
  ``obstacle_share`` of its volume (measured on a lattice against the map's cylinders and cubes; R_start
  and R_goal never are). A checker without a map has none.
* FREEVOL (§2.1 (2)): the valid share of uniform random configurations whose tool point falls in a
  region, from ``freevol_per_region`` samples per region (at least ``freevol_min_samples``), with a
  Jeffreys prior; a region no sample reached gets ``freevol_unreached`` (the arm rarely reaches it).
  Under half of uniform configurations put the tool in the box, so regions hold ~7 samples each at the
  default granularity: more would cost ~4 ms per 1000 on every plan (the time target is 50 ms).
* Orientation: "harvest" by default; Chen's SO(3) (``orientation="so3"``) makes more samples
  unreachable or too far in joint space; "harvest_blend" turns the start tree's samples part of the way
  back to the start's tool orientation (the start is no harvest pose).
* The lead region: from each root's side, the order's first region its tree has not reached, with
  probability ``lead_share``; otherwise a region of the order it has reached, uniformly.
* RM.ispath (line 14) with ``roots="start"``: q_goal joins when a vertex within ``goal_radius`` (joint
  space) has a free edge to it. The straight start–goal edge is tried once before the first round (it
  solves an unobstructed problem without any decomposition).
* Samples are drawn ``batch`` at a time (one IK call): q_nearest is found against the roadmap as it was
  at the start of the batch, which vectorises the hot path.
* ``granularity = 1`` is the ablation: one region, the whole box; positions uniform in it, the same
  Algorithm 2, roadmap and bridge; no obstacle regions, weights or feedback (FREEVOL samples are still
  drawn, for the random IK seeds).
"""
from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from scipy.spatial.transform import Rotation

from harvest.planning.arm_model import ArmModel
from harvest.planning.chain import Chain, fk_batch
from harvest.planning.collision import CollisionChecker
from harvest.planning.counting_checker import batches_natively
from harvest.planning.ik import IkConfig, ik_batch
from harvest.planning.ompl_setup import state_of
from harvest.planning.python_planner import PythonPlanner, RunSettings, plan_with
from harvest.planning.smoothing import DEFAULT_SMOOTHER, SMOOTHERS, segment_free_batched
from harvest.planning.types import PlanResult
from harvest.planning.workspace_regions import WorkspaceGrid, obstacle_shares, scene_cylinders

__all__ = ["RegionGuidedConfig", "WorkspaceGrid", "RegionSearch", "RegionGuidedPlanner", "region_guided_search",
           "plan_region_guided", "ORIENTATIONS", "ROOTS"]

log = logging.getLogger(__name__)

#: Orientation sets of Algorithm 2's pose sample: Bac 2015's harvest-constrained azimuths, or SO(3) (Chen).
ORIENTATIONS = ("harvest", "harvest_blend", "so3")
#: Roots of the roadmap: Alg. 1 line 2's q_start alone, or q_start and q_goal (see the module docstring).
ROOTS = ("start", "start_goal")


@dataclass(frozen=True, slots=True)
class RegionGuidedConfig:
    """Settings of the region-guided planner. Chen 2023 gives the structure, not these numbers (ASSUMPTION
    unless a section is cited). Units m, rad, s.

    granularity: regions per workspace axis; Chen 2023 §3.3 finds 3–6 best, time rising beyond 6. 1 is
        the ablation (one region, no guidance).
    workspace_margin_m: the grid box is the start/goal TCP box grown by this much on every side.
    p1: probability of a random exploration order (Alg. 1 lines 5–6).
    p2: probability of ending a round after a sample that adds neither coverage nor connectivity
        (Alg. 1 line 19).
    c1, c2: coverage and connectivity gains at or below which a sample counts as stalled (Alg. 1 l.17).
    n_max: samples per round (Alg. 1 line 11).
    freevol_per_region, freevol_min_samples, freevol_max_samples: uniform random configurations for
        FREEVOL (§2.1 (2)): this many per region, clipped to [min, max]. freevol_unreached: FREEVOL of a
        region no sample reached.
    obstacle_share, obstacle_points_per_axis: share of a region's volume in obstacles from which it is an
        obstacle region, and the lattice (points per region axis) that measures it.
    fine_cells: coverage mesh cells per region axis for COV (§2.1 (1)).
    stall_penalty: factor on the weight of the region the search is stuck in (§2.2.2 "significantly").
    lead_share: share of samples in the lead (frontier) region of the order; the rest are spread over the
        regions the search has reached.
    orientation: "harvest" (approach horizontal, azimuth in ``azimuth_range_deg``, Bac 2015 §2.3.2's
        −60..60°, widened to include the goal's), "harvest_blend" (the start tree's samples turned part of
        the way back to the start's tool orientation) or "so3" (uniform, Chen 2023 Alg. 2 line 5).
    ik_seeds_near, ik_seeds_random: IK seeds per pose: the roadmap vertices nearest in the workspace
        (FindNearestInW) and random ones (valid FREEVOL configurations of the sampled region).
    ik_iterations, ik_tolerance_m, ik_tolerance_rad: the IK budget and its convergence tolerance.
    distinct: solutions whose joints all differ by less than this count as one.
    alpha_min, alpha_max: joint-space distance a sample must keep from, and may move from, q_nearest
        (Alg. 2 line 15 and §2.2.1's maximum joint change).
    connect_k, connect_radius: edges tried from a new vertex to the nearest vertices of other components.
    goal_radius: joint-space distance within which a vertex tries the edge to q_goal (RM.ispath, with
        ``roots="start"``).
    batch: pose samples per IK call.
    roots: "start_goal" (the roadmap grows from q_start and q_goal) or "start" (Alg. 1 line 2); see the
        module docstring for why the default departs.
    bridge_step: step (rad) of the greedy connect towards the other tree after each vertex; 0 = none.
    uniform_fraction, uniform_step: share of samples drawn uniformly in the configuration space instead of
        by Algorithm 2 (an RRT extension of at most ``uniform_step`` from the nearest vertex of one tree,
        then the greedy connect), drawn per sample, 0 = none; see the module docstring for why.
    far_extend: a pose sample whose nearest solution is farther than ``alpha_max`` adds an RRT step of
        ``alpha_max`` towards it instead of nothing (module docstring).
    motion_resolution: joint-space step of edge checks (rad or m); equal to the final dense check, so a
        roadmap path never fails it.
    max_iterations: the budget, in Algorithm 2 samples: spent, the planner gives up (TIMEOUT, and the
        pipeline's fallback takes over); a budget in samples, so the same seed plans the same path on an
        idle machine or a busy one.
    timeout_s: the wall-clock safety cap; hitting it first is reported in the reason.
    simplify, smoother, shortcut_attempts: smooth the found path (Chen 2023 §3.2 smooths every planner's
        path) with a smoother of :mod:`harvest.planning.smoothing`, on the planner's checker.
    """

    granularity: int = 4
    workspace_margin_m: float = 0.3
    p1: float = 0.1
    p2: float = 0.1
    c1: int = 0
    c2: int = 0
    n_max: int = 60
    freevol_per_region: int = 10
    freevol_min_samples: int = 1000
    freevol_max_samples: int = 8000
    freevol_unreached: float = 0.05
    obstacle_share: float = 0.5
    obstacle_points_per_axis: int = 4
    fine_cells: int = 3
    stall_penalty: float = 4.0
    lead_share: float = 0.5
    orientation: str = "harvest"
    azimuth_range_deg: tuple[float, float] = (-60.0, 60.0)
    ik_seeds_near: int = 1
    ik_seeds_random: int = 1
    ik_iterations: int = 30
    ik_tolerance_m: float = 1e-3
    ik_tolerance_rad: float = 1e-2
    distinct: float = 0.05
    alpha_min: float = 0.05
    alpha_max: float = 2.0
    connect_k: int = 1
    connect_radius: float = 2.0
    goal_radius: float = 1.5
    batch: int = 8
    roots: str = "start_goal"
    bridge_step: float = 0.3
    uniform_fraction: float = 0.1
    uniform_step: float = 1.0
    far_extend: bool = True
    motion_resolution: float = 0.01
    max_iterations: int = 3000
    timeout_s: float = 10.0
    final_check_resolution: float = 0.01
    simplify: bool = True
    smoother: str = DEFAULT_SMOOTHER
    shortcut_attempts: int = 60

    def __post_init__(self):
        if not 0.0 <= self.uniform_fraction <= 1.0:
            raise ValueError(f"RegionGuidedConfig.uniform_fraction: a share in [0, 1], got {self.uniform_fraction}")
        if not self.uniform_step > 0:
            raise ValueError(f"RegionGuidedConfig.uniform_step: must be > 0 rad, got {self.uniform_step}")
        if not 1 <= self.granularity <= 12:
            raise ValueError(f"RegionGuidedConfig.granularity: 1 (the ablation) or Chen 2023 §3.3's 2..12, "
                             f"got {self.granularity}")
        for f in ("p1", "p2", "lead_share", "obstacle_share", "freevol_unreached"):
            if not 0.0 <= getattr(self, f) <= 1.0:
                raise ValueError(f"RegionGuidedConfig.{f}: a probability in [0, 1], got {getattr(self, f)}")
        for f in ("timeout_s", "motion_resolution", "final_check_resolution", "alpha_max", "connect_radius",
                  "goal_radius", "workspace_margin_m", "ik_tolerance_m", "ik_tolerance_rad", "distinct"):
            if not getattr(self, f) > 0:
                raise ValueError(f"RegionGuidedConfig.{f}: must be > 0, got {getattr(self, f)}")
        for f in ("max_iterations", "n_max", "batch", "ik_iterations", "fine_cells", "obstacle_points_per_axis",
                  "ik_seeds_near"):
            if int(getattr(self, f)) < 1:
                raise ValueError(f"RegionGuidedConfig.{f}: must be >= 1, got {getattr(self, f)}")
        for f in ("ik_seeds_random", "freevol_per_region", "freevol_max_samples", "connect_k", "shortcut_attempts"):
            if int(getattr(self, f)) < 0:
                raise ValueError(f"RegionGuidedConfig.{f}: must be >= 0, got {getattr(self, f)}")
        if not 0 <= self.alpha_min < self.alpha_max:
            raise ValueError(f"RegionGuidedConfig.alpha_min: must be in [0, alpha_max), got {self.alpha_min}")
        if self.roots not in ROOTS:
            raise ValueError(f"RegionGuidedConfig.roots: one of {ROOTS}, got {self.roots!r}")
        if not self.bridge_step >= 0:
            raise ValueError(f"RegionGuidedConfig.bridge_step: must be >= 0 (0 = none), got {self.bridge_step}")
        if self.orientation not in ORIENTATIONS:
            raise ValueError(f"RegionGuidedConfig.orientation: one of {ORIENTATIONS}, got {self.orientation!r}")
        lo, hi = self.azimuth_range_deg
        if not -180.0 <= lo <= hi <= 180.0:
            raise ValueError(f"RegionGuidedConfig.azimuth_range_deg: lo <= hi within ±180, "
                             f"got {self.azimuth_range_deg}")
        if self.smoother not in SMOOTHERS:
            raise ValueError(f"RegionGuidedConfig.smoother: one of {SMOOTHERS}, got {self.smoother!r}")


def _attribute(checker, name: str, default=None):
    """``checker.name``, looking through a counting wrapper (``.inner``) when the wrapper lacks it."""
    while checker is not None:
        if hasattr(checker, name):
            return getattr(checker, name)
        checker = getattr(checker, "inner", None)
    return default


def _skipped_fruit(checker) -> int:
    """The fruit instance the checker ignores (fast checker ``skip_fruit``, FCL ``excluded_fruit``), −1 if none."""
    skip = _attribute(checker, "skip_fruit")
    if skip is None:
        skip = _attribute(checker, "excluded_fruit")
    return -1 if skip is None else int(skip)


def _edge_free(checker: CollisionChecker, a: np.ndarray, b: np.ndarray, resolution: float) -> bool:
    """The straight joint-space edge a→b is free at ``resolution`` per joint (batched, middle first, stopping
    at the first colliding chunk: :func:`~harvest.planning.smoothing.segment_free_batched`)."""
    return segment_free_batched(checker, a, b, resolution)


def _free_steps(checker: CollisionChecker, origin: np.ndarray, target: np.ndarray, steps: int,
                resolution: float) -> int:
    """How many of the ``steps`` equal steps of the straight line origin → target are free, each step's edge
    checked at ``resolution`` (the configurations :func:`_edge_free` checks step by step). A natively
    batching checker gets them in chunks of 1, 2, 4, … steps, one ``check_batch`` per chunk, stopping at the
    chunk with the first collision: a handful of calls for a long connect instead of one per step."""
    ends = origin + (target - origin) * (np.arange(steps + 1) / steps)[:, None]
    if not batches_natively(checker):
        for k in range(steps):
            if not _edge_free(checker, ends[k], ends[k + 1], resolution):
                return k
        return steps
    m = max(1, int(np.ceil(np.max(np.abs(ends[1] - ends[0])) / resolution - 1e-12)))   # states per step
    line = origin + (target - origin) * (np.arange(1, steps * m + 1) / (steps * m))[:, None]
    done, size = 0, 1
    while done < steps:
        hi = min(steps, done + size)
        free = checker.check_batch(line[done * m:hi * m])
        if not free.all():
            return done + int(np.argmin(free)) // m
        done, size = hi, size * 2
    return steps


def _length(d: np.ndarray) -> float:
    """Euclidean length of one vector: what ``np.linalg.norm(d)`` computes (sqrt of d·d), without its
    Python-level dispatch; the planner takes thousands per plan."""
    return math.sqrt(float(d.dot(d)))


def _drop_collinear(path: np.ndarray, checker: CollisionChecker, resolution: float, tol: float = 1e-9) -> np.ndarray:
    """The path without vertices that lie on the straight segment between their neighbours (the greedy
    connect's intermediate vertices): the same motion, fewer waypoints for the smoother. A merged segment is
    checked again at ``resolution`` (its samples fall between its steps' samples, and a dense check of the
    merged segment can meet a contact the steps' checks stepped over); where it is not free the run's
    vertices stay."""
    keep = [0]
    for i in range(1, len(path)):
        if i < len(path) - 1:
            ab, bc = path[i] - path[keep[-1]], path[i + 1] - path[i]
            if _length(ab) * _length(bc) - float(ab @ bc) <= tol:
                continue                                   # on the line from the last kept vertex
        if i - keep[-1] > 1 and not _edge_free(checker, path[keep[-1]], path[i], resolution):
            keep.extend(range(keep[-1] + 1, i))            # the merged run collides: keep its steps
        keep.append(i)
    return path[keep].copy()


class _Roadmap:
    """Vertices (joint vectors, world TCP positions, located and sampled regions), undirected edges, and
    the connected component of each vertex."""

    def __init__(self, n_joints: int, capacity: int):
        self.q = np.zeros((capacity, n_joints))
        self.tcp = np.zeros((capacity, 3))
        self.region = np.zeros(capacity, np.int64)
        self.sampled = np.zeros(capacity, np.int64)
        self.component = np.zeros(capacity, np.int64)
        self.size = 0
        self.edges: list[tuple[int, int, float]] = []

    def add(self, q: np.ndarray, tcp: np.ndarray, region: int, sampled: int) -> int:
        v = self.size
        if v == len(self.q):
            grow = len(self.q)
            self.q = np.vstack([self.q, np.zeros_like(self.q[:grow])])
            self.tcp = np.vstack([self.tcp, np.zeros((grow, 3))])
            for name in ("region", "sampled", "component"):
                setattr(self, name, np.concatenate([getattr(self, name), np.zeros(grow, np.int64)]))
        self.q[v], self.tcp[v], self.region[v], self.sampled[v] = q, tcp, region, sampled
        self.component[v] = v       # a component of its own
        self.size += 1
        return v

    def connected(self, a: int, b: int) -> bool:
        return bool(self.component[a] == self.component[b])

    def connect(self, a: int, b: int, cost: float) -> None:
        self.edges.append((a, b, cost))
        ca, cb = self.component[a], self.component[b]
        if ca != cb:
            comp = self.component[:self.size]
            comp[comp == cb] = ca      # merge: relabel b's component

    def path(self, a: int, b: int) -> list[int]:
        """Shortest (joint-space length) vertex path a → b over the edges (``scipy.sparse.csgraph``)."""
        i, j, c = (np.array(x) for x in zip(*self.edges))
        # csgraph reads a stored zero as "no edge": two coincident vertices still join at a tiny cost.
        graph = csr_matrix((np.maximum(c, 1e-12), (i, j)), shape=(self.size, self.size))
        _, prev = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        out = [b]
        while out[-1] != a:
            out.append(int(prev[out[-1]]))
        return out[::-1]


@dataclass
class RegionSearch:
    """What one search did: the vertex path (or None), the roadmap's vertices with the region each was
    sampled in (``sampled``: −1 for q_start and q_goal, −2 for the bridge's steps, −3 for unguided samples, −4
    for far extensions), its tool point (``tcp``,
    world frame; the pose sample's position for a guided vertex) and the region that lies in (``region``),
    the exploration orders drawn, the obstacle regions and the counters behind the PlanResult's reason."""

    grid: WorkspaceGrid
    path: np.ndarray | None
    q: np.ndarray
    tcp: np.ndarray
    region: np.ndarray
    sampled: np.ndarray
    orders: list[list[int]]
    blocked: np.ndarray
    freevol: np.ndarray
    stats: dict = field(default_factory=dict)


def _orientations(rng: np.random.Generator, count: int, kind: str, azimuth_rad: tuple[float, float],
                  world_R_start: np.ndarray, from_start: np.ndarray) -> np.ndarray:
    """(count, 3, 3) world rotations of the tool for Algorithm 2's pose samples.

    "harvest": harvest-constrained (z = the approach axis a(φ) of
    :func:`~harvest.planning.harvest_pose.approach_axis` at a uniform azimuth φ, y straight down, x = y × z).
    "harvest_blend": the same, but the samples of the start's tree (``from_start``) are turned back towards
    the start's tool orientation by a uniform fraction of the geodesic between them, so that their set holds
    the start's orientation, the harvest ones and the way between. "so3": uniform.
    """
    if kind == "so3":
        return Rotation.random(count, random_state=rng).as_matrix()
    phi = rng.uniform(azimuth_rad[0], azimuth_rad[1], size=count)
    a = np.column_stack([-np.sin(phi), np.cos(phi), np.zeros(count)])
    y = np.broadcast_to([0.0, 0.0, -1.0], (count, 3))
    out = np.stack([np.cross(y, a), y, a], axis=2)
    if kind == "harvest_blend" and from_start.any():
        harvest = Rotation.from_matrix(out[from_start])
        start = Rotation.from_matrix(world_R_start)
        way = (start.inv() * harvest).as_rotvec()
        out[from_start] = (start * Rotation.from_rotvec(way * rng.random(len(way))[:, None])).as_matrix()
    return out


def _azimuth(world_T_tcp: np.ndarray) -> float:
    """φ_EE of a tool pose: the azimuth of its approach (z) axis, a(φ) = (−sin φ, cos φ, 0)."""
    a = world_T_tcp[:3, 2]
    return float(np.arctan2(-a[0], a[1]))


def region_guided_search(arm: ArmModel, chain: Chain, checker: CollisionChecker, q_start: np.ndarray,
                         q_goal: np.ndarray, rng: np.random.Generator, config: RegionGuidedConfig,
                         should_stop=lambda: False) -> RegionSearch:
    """Algorithm 1 with Algorithm 2's sampler from ``q_start`` to ``q_goal`` on ``checker`` (whose map gives
    the obstacle regions and whose mount, ``world_T_base``, puts the grid in the world frame)."""
    c = config
    t0 = time.perf_counter()
    n = arm.nq
    world_T_base = np.asarray(_attribute(checker, "world_T_base", np.eye(4)), float)
    ends = fk_batch(chain, np.stack([q_start, q_goal]), world_T_base)
    p_start, p_goal = ends[0, :3, 3], ends[1, :3, 3]
    grid = WorkspaceGrid(np.minimum(p_start, p_goal) - c.workspace_margin_m,
                         np.maximum(p_start, p_goal) + c.workspace_margin_m, c.granularity)
    r_start, r_goal = (int(r) for r in grid.locate(np.stack([p_start, p_goal])))
    box_lo, box_hi = grid.boxes()
    phi_goal = np.degrees(_azimuth(ends[1]))
    lo_deg, hi_deg = c.azimuth_range_deg
    azimuths = (np.radians(min(lo_deg, phi_goal)), np.radians(max(hi_deg, phi_goal)))
    ik_config = IkConfig(max_iterations=c.ik_iterations, position_tolerance=c.ik_tolerance_m,
                         rotation_tolerance=c.ik_tolerance_rad)
    guided = grid.n > 1

    # -- the discrete workspace: obstacle regions from the map (§2.1), FREEVOL (§2.1 (2)) ------------------
    blocked = np.zeros(grid.n, bool)
    if guided:
        share = obstacle_shares(grid, scene_cylinders(checker), c.obstacle_points_per_axis,
                                _skipped_fruit(checker))
        blocked = share >= c.obstacle_share
        blocked[[r_start, r_goal]] = False
    # FREEVOL: the valid share of uniform random configurations whose tool point falls in each region. The
    # valid ones are kept, by region, as the random IK seeds of Alg. 2 (a uniform configuration whose tool
    # point lies in the sampled region); the ablation draws them too, so both use the same sampler.
    freevol_samples = int(np.clip(c.freevol_per_region * grid.n, c.freevol_min_samples, c.freevol_max_samples))
    qs = rng.uniform(arm.lower, arm.upper, size=(freevol_samples, n))
    regions = grid.locate(fk_batch(chain, qs, world_T_base)[:, :3, 3]) if freevol_samples else np.zeros(0, np.int64)
    inside = np.flatnonzero(regions >= 0)
    free = checker.check_batch(qs[inside]) if len(inside) else np.zeros(0, bool)
    total = np.bincount(regions[inside], minlength=grid.n).astype(float)
    valid = np.bincount(regions[inside][free], minlength=grid.n).astype(float)
    freevol = np.where(total > 0, (valid + 0.5) / (total + 1.0), c.freevol_unreached)
    pool = inside[free][np.argsort(regions[inside][free], kind="stable")]
    pool_q = qs[pool]
    pool_count = valid.astype(np.int64)
    pool_first = np.concatenate([[0], np.cumsum(pool_count)[:-1]])

    def random_seeds(chosen: np.ndarray, per: int) -> np.ndarray:
        """(k, per, n) random IK seeds: valid FREEVOL configurations of each sample's region, uniform
        configurations where the region has none."""
        out = rng.uniform(arm.lower, arm.upper, size=(len(chosen), per, n))
        cnt = pool_count[chosen]
        has = cnt > 0
        if has.any() and per:
            pick = pool_first[chosen][:, None] + (rng.random((len(chosen), per)) * cnt[:, None]).astype(np.int64)
            out[has] = pool_q[pick[has]]
        return out

    setup_s = time.perf_counter() - t0
    penalty = np.ones(grid.n)
    sel = np.zeros(grid.n)
    conn = np.zeros(grid.n)
    fine = grid.cell / c.fine_cells
    covered: set[tuple[int, int, int]] = set()
    cov = np.zeros(grid.n)

    rm = _Roadmap(n, 256)
    v_start = rm.add(q_start, p_start, r_start, -1)      # Alg. 1 line 2: the roadmap's root
    covered.add(tuple(np.floor((p_start - grid.lower) / fine).astype(int)))
    v_goal = -1
    orders: list[list[int]] = []
    counters = {"samples": 0, "ik_converged": 0, "no_solution": 0, "too_near": 0, "too_far": 0,
                "distinct_solutions": 0, "edges_tried": 0,
                "all_collide": 0, "uniform": 0, "far_extended": 0}

    def weights() -> np.ndarray:
        # UpdateWeights (Alg. 1 line 8): FREEVOL alone before exploring (§2.1), then low coverage and
        # connectivity, stall penalties (§2.2.2) and repeated selection raise a region's cost.
        gain = 1.0 + cov / c.fine_cells ** 3 + conn / (1.0 + conn)
        return penalty * (1.0 + sel / c.n_max) / (freevol * gain)

    def add_vertex(q: np.ndarray, p: np.ndarray, region: int, sampled: int, near: int) -> int:
        """RM.update (Alg. 1 line 13): the vertex, its edge to q_nearest, then to other components."""
        v = rm.add(q, p, region, sampled)
        cell = tuple(np.floor((p - grid.lower) / fine).astype(int))
        if cell not in covered and region >= 0:
            covered.add(cell)
            cov[region] += 1
        d = np.linalg.norm(rm.q[:v] - q, axis=1)
        others = [near] + [int(w) for w in np.argsort(d)[:c.connect_k + 1] if w != near]
        for w in others:
            if rm.connected(w, v) or (w != near and d[w] > c.connect_radius):
                continue
            counters["edges_tried"] += 1
            if _edge_free(checker, rm.q[w], q, c.motion_resolution):
                rm.connect(w, v, float(d[w]))
                if rm.region[w] != region and region >= 0 and rm.region[w] >= 0:
                    conn[region] += 1
                    conn[rm.region[w]] += 1
        return v

    def steer(a: int, target: np.ndarray, w: int) -> bool:
        """From vertex a straight towards ``target`` in steps of ``bridge_step``, keeping every free step as a
        vertex; on arrival the last step joins vertex w (q_goal's new vertex when w < 0). Whether it arrived."""
        origin = rm.q[a].copy()
        steps = max(1, int(np.ceil(_length(target - origin) / c.bridge_step)))
        qs = origin + (target - origin) * (np.arange(1, steps + 1) / steps)[:, None]
        counters["edges_tried"] += 1
        free = _free_steps(checker, origin, target, steps, c.motion_resolution)
        kept = min(free, steps - 1)
        tcp = fk_batch(chain, qs[:kept], world_T_base)[:, :3, 3] if kept else np.zeros((0, 3))
        regions = grid.locate(tcp) if kept else np.zeros(0, np.int64)
        last = a
        for k in range(kept):
            u = rm.add(qs[k], tcp[k], int(regions[k]), -2)
            rm.connect(last, u, _length(rm.q[last] - qs[k]))
            last = u
        if free < steps:
            return False
        if w < 0:
            w = rm.add(q_goal, p_goal, r_goal, -1)
        rm.connect(last, w, _length(rm.q[last] - qs[-1]))
        return True

    def bridge(v: int) -> int:
        """Greedy connect (RRT-Connect's) from v towards the nearest vertex of the other root's tree, or with
        ``roots="start"`` towards q_goal itself (RM.ispath's local planner), in steps of ``bridge_step``,
        keeping every free step as a vertex. Returns q_goal's vertex when this added it, else −1."""
        if v_goal < 0:
            return rm.size - 1 if rm.connected(v, v_start) and steer(v, q_goal, -1) else -1
        if not rm.connected(v, v_start) and not rm.connected(v, v_goal):
            return -1
        other = v_goal if rm.connected(v, v_start) else v_start
        members = np.flatnonzero(rm.component[:rm.size] == rm.component[other])
        w = int(members[np.argmin(np.linalg.norm(rm.q[members] - rm.q[v], axis=1))])
        steer(v, rm.q[w].copy(), w)
        return -1

    def try_goal(v: int) -> int:
        """RM.ispath (Alg. 1 line 14): q_goal joins the roadmap through a free edge from a near vertex."""
        if _length(rm.q[v] - q_goal) > c.goal_radius:
            return -1
        counters["edges_tried"] += 1
        if not _edge_free(checker, rm.q[v], q_goal, c.motion_resolution):
            return -1
        g = rm.add(q_goal, p_goal, r_goal, -1)
        rm.connect(v, g, _length(rm.q[v] - q_goal))
        return g

    reached_cache: dict[int, tuple[tuple[int, int], np.ndarray]] = {}

    def reached(root: int) -> np.ndarray:
        """(n,) whether the root's component has a vertex in each region (cached until the roadmap changes)."""
        key = (rm.size, len(rm.edges))
        hit = reached_cache.get(root)
        if hit is None or hit[0] != key:
            members = rm.region[:rm.size][rm.component[:rm.size] == rm.component[root]]
            mask = np.zeros(grid.n + 1, bool)            # the last slot takes region −1 (outside the box)
            mask[members] = True
            hit = (key, mask[:grid.n])
            reached_cache[root] = hit
        return hit[1]

    def frontier(order: list[int], root: int) -> int:
        """Index in the order of the lead region: the first after the last one the root's component reached."""
        got = np.flatnonzero(reached(root)[np.asarray(order)])
        return min(int(got.max(initial=0)) + 1, len(order) - 1)

    def sample_regions(order: list[int], k: int) -> tuple[np.ndarray, np.ndarray]:
        """The regions of k samples and the root (v_start or v_goal) of the tree each one extends. From a
        root's side: the lead region (the first the root's component has not reached, along the order from
        its end) with probability lead_share, else one of the order's regions it has reached, uniformly."""
        roots = np.full(k, v_start)
        if len(order) == 1:
            if two_trees():
                roots = np.where(rng.random(k) < 0.5, v_start, v_goal)
            return np.full(k, order[0]), roots
        front = frontier(order, v_start)
        lead = rng.random(k) < c.lead_share
        out = np.where(lead, front, rng.integers(0, front + 1, size=k))
        if two_trees():
            back = len(order) - 1 - frontier(order[::-1], v_goal)
            from_goal = rng.random(k) < 0.5
            out = np.where(from_goal, np.where(lead, back, rng.integers(back, len(order), size=k)), out)
            roots = np.where(from_goal, v_goal, v_start)
        return np.asarray(order)[out], roots

    def two_trees() -> bool:
        return c.roots == "start_goal" and v_goal >= 0 and not done()

    def grow_from(v: int) -> None:
        """After each new vertex: RM.ispath's edge to q_goal while the goal is not in the roadmap
        (``roots="start"``), then the greedy connect towards the other tree."""
        nonlocal v_goal
        if v_goal < 0:
            v_goal = try_goal(v)
        if c.bridge_step > 0 and not done():
            g = bridge(v)
            v_goal = g if g >= 0 else v_goal

    def uniform_extend() -> None:
        """One unguided sample: a uniform random configuration, the nearest vertex (joint space) of one
        root's tree, a step of at most ``uniform_step`` towards it (RRT's extend), then the greedy connect."""
        root = v_goal if two_trees() and rng.random() < 0.5 else v_start
        q_rand = rng.uniform(arm.lower, arm.upper)
        members = np.flatnonzero(rm.component[:rm.size] == rm.component[root])
        near = int(members[np.argmin(np.linalg.norm(rm.q[members] - q_rand, axis=1))])
        d = q_rand - rm.q[near]
        dist = _length(d)
        if dist < c.alpha_min:
            return
        q = rm.q[near] + d * min(1.0, c.uniform_step / dist)
        if not checker.is_free(q) or not _edge_free(checker, rm.q[near], q, c.motion_resolution):
            return
        p = fk_batch(chain, q[None], world_T_base)[0, :3, 3]
        v = rm.add(q, p, int(grid.locate(p)[0]), -3)
        rm.connect(near, v, _length(q - rm.q[near]))
        grow_from(v)

    # The straight line first: in an unobstructed scene there is nothing to guide.
    if _edge_free(checker, q_start, q_goal, c.motion_resolution):
        v_goal = rm.add(q_goal, p_goal, r_goal, -1)
        rm.connect(v_start, v_goal, _length(q_goal - q_start))
    elif c.roots == "start_goal":
        v_goal = rm.add(q_goal, p_goal, r_goal, -1)
    iterations = 0
    capped = False
    stalls = 0
    dropped = False

    def done() -> bool:
        return v_goal >= 0 and rm.connected(v_start, v_goal)

    while not done() and iterations < c.max_iterations and not should_stop():
        if time.perf_counter() - t0 >= c.timeout_s:
            capped = True
            break
        if not guided:
            order = [0]
        elif rng.random() < c.p1:
            order = grid.random_order(r_start, r_goal, blocked, rng)               # Alg. 1 line 6
        else:
            order = grid.shortest_order(r_start, r_goal, weights(), blocked)       # Alg. 1 lines 8–9
        if not order:
            blocked[:] = False       # the obstacle regions cut the goal off: explore without them
            dropped = True
            continue
        orders.append(order)
        prev_cov, prev_con = len(covered), float(conn.sum())
        i = 0
        stop_round = False
        while i < c.n_max and not stop_round and not done():
            k = min(c.batch, c.n_max - i, c.max_iterations - iterations)
            if k <= 0 or should_stop():
                break
            if time.perf_counter() - t0 >= c.timeout_s:
                capped = True
                break
            # The unguided share, drawn per sample: this many of the batch's k samples are uniform extensions.
            unguided = int((rng.random(k) < c.uniform_fraction).sum()) if c.uniform_fraction > 0 else 0
            for _ in range(unguided):
                iterations += 1
                i += 1
                counters["samples"] += 1
                counters["uniform"] += 1
                uniform_extend()
                if done():
                    break
            k -= unguided
            if k <= 0 or done():
                continue
            # Alg. 2 lines 1–5: positions uniform in the chosen regions, and orientations.
            chosen, roots = sample_regions(order, k)
            np.add.at(sel, chosen, 1)
            pos = rng.uniform(box_lo[chosen], box_hi[chosen])
            targets = np.zeros((k, 4, 4))
            targets[:, :3, :3] = _orientations(rng, k, c.orientation, azimuths, ends[0, :3, :3],
                                               roots == v_start)
            targets[:, :3, 3] = pos
            targets[:, 3, 3] = 1.0
            # FindNearestInW (line 13) over the sample's tree, and the IK seeds: the nearest vertices in the
            # workspace, plus random.
            dw = np.linalg.norm(rm.tcp[None, :rm.size] - pos[:, None], axis=2)
            if two_trees():
                dw[rm.component[:rm.size][None] != rm.component[roots][:, None]] = np.inf
            near = (np.argmin(dw, axis=1)[:, None] if c.ik_seeds_near == 1     # the same index, no sort
                    else np.argsort(dw, axis=1)[:, :c.ik_seeds_near])
            if near.shape[1] < c.ik_seeds_near:
                near = np.pad(near, ((0, 0), (0, c.ik_seeds_near - near.shape[1])), mode="edge")
            seeds = np.concatenate([rm.q[near], random_seeds(chosen, c.ik_seeds_random)], axis=1)
            ik = ik_batch(chain, targets, seeds, np.broadcast_to(world_T_base, (k, 4, 4)), ik_config)   # line 6
            conv = ik.converged
            ok = np.zeros_like(conv)
            if conv.any():
                ok[conv] = checker.check_batch(ik.q[conv])                                            # lines 8–12
            counters["ik_converged"] += int(conv.sum())
            for b in range(k):
                iterations += 1
                i += 1
                counters["samples"] += 1
                sols = ik.q[b][ok[b]]
                if len(sols) == 0:
                    counters["no_solution"] += 1
                    counters["all_collide"] += int(conv[b].any())
                    continue
                distinct = [sols[0]]
                for s in sols[1:]:
                    if all(np.max(np.abs(s - t)) >= c.distinct for t in distinct):
                        distinct.append(s)
                counters["distinct_solutions"] += len(distinct)
                q_nearest = rm.q[near[b, 0]]
                dq = [_length(s - q_nearest) for s in distinct]
                best = int(np.argmin(dq))                                                           # line 14
                if dq[best] < c.alpha_min:                                                          # line 15
                    counters["too_near"] += 1
                elif dq[best] > c.alpha_max:                                                        # §2.2.1
                    counters["too_far"] += 1
                    if c.far_extend:
                        q_far = q_nearest + (distinct[best] - q_nearest) * (c.alpha_max / dq[best])
                        if checker.is_free(q_far) and _edge_free(checker, q_nearest, q_far, c.motion_resolution):
                            p = fk_batch(chain, q_far[None], world_T_base)[0, :3, 3]
                            v = rm.add(q_far, p, int(grid.locate(p[None])[0]), -4)
                            rm.connect(int(near[b, 0]), v, _length(q_far - q_nearest))
                            counters["far_extended"] += 1
                            grow_from(v)
                            if done():
                                break
                else:
                    q = distinct[best]
                    v = add_vertex(q, pos[b], int(grid.locate(pos[b])[0]), int(chosen[b]), int(near[b, 0]))
                    grow_from(v)
                    if done():
                        break
                cov_gain, con_gain = len(covered) - prev_cov, float(conn.sum()) - prev_con
                prev_cov, prev_con = len(covered), float(conn.sum())
                if guided and cov_gain <= c.c1 and con_gain <= c.c2 and rng.random() < c.p2:      # lines 17–20
                    # Feedback (§2.2.2): the order's frontier is where the search is stuck; weight it up.
                    stalls += 1
                    penalty[order[frontier(order, v_start)]] *= c.stall_penalty
                    stop_round = True
                    break
    capped = capped or bool(should_stop()) and not done() and iterations < c.max_iterations
    stats = {"iterations": iterations, "orders": len(orders), "vertices": rm.size, "stalls": stalls,
             "blocked_regions": int(blocked.sum()), "freevol_samples": freevol_samples, "setup_s": setup_s,
             "time_s": time.perf_counter() - t0, "wall_clock_cap_hit": capped,
             "obstacle_regions_dropped": dropped, **counters}
    path = None
    if done():
        path = _drop_collinear(rm.q[rm.path(v_start, v_goal)], checker, c.motion_resolution)
    return RegionSearch(grid, path, rm.q[:rm.size].copy(), rm.tcp[:rm.size].copy(), rm.region[:rm.size].copy(),
                        rm.sampled[:rm.size].copy(), orders, blocked, freevol, stats)


class RegionGuidedPlanner(PythonPlanner):
    """Chen 2023 Algorithm 1 over an OMPL RealVectorStateSpace of the arm's joints."""

    def __init__(self, si: ob.SpaceInformation, arm: ArmModel, checker: CollisionChecker,
                 rng: np.random.Generator, config: RegionGuidedConfig = RegionGuidedConfig()):
        super().__init__(si, "RegionGuided", arm, checker, rng, config)
        self.search: RegionSearch | None = None

    def describe(self, found: bool) -> str:
        st = self.stats
        if not found:
            why = (f"the wall-clock cap of {self.config.timeout_s:g} s hit first" if st.get("wall_clock_cap_hit")
                   else f"the budget of {self.config.max_iterations} samples spent")
            return (f"{why}: {st.get('iterations', 0)} samples, {st.get('orders', 0)} orders, "
                    f"{st.get('vertices', 0)} vertices")
        return (f"{st['vertices']} roadmap vertices from {st['iterations']} guided samples, "
                f"{st['orders']} exploration orders, {st['blocked_regions']} obstacle regions")

    def solve(self, ptc) -> ob.PlannerStatus:
        q_start, q_goal = self.query()
        self.search = region_guided_search(self.arm, self.chain, self.checker, q_start, q_goal, self.rng,
                                           self.config, should_stop=ptc)
        self.stats = self.search.stats
        if self.search.path is None:
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        path = og.PathGeometric(self.si_)
        for q in self.search.path:
            path.append(state_of(self.si_, q))
        self.getProblemDefinition().addSolutionPath(path)
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)


def plan_region_guided(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                       rng: np.random.Generator, config: RegionGuidedConfig = RegionGuidedConfig(),
                       stamp_ns: int = 0) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` by the region-guided planner (same checker,
    smoother and dense final check as the baselines)."""
    c = config
    run = RunSettings(name="region-guided planner", timeout_s=c.timeout_s, motion_resolution=c.motion_resolution,
                      final_check_resolution=c.final_check_resolution, simplify=c.simplify,
                      shortcut_attempts=c.shortcut_attempts, smoother=c.smoother)
    return plan_with(lambda si: RegionGuidedPlanner(si, arm, checker, rng, c), arm, checker, start, goal, rng, run,
                     stamp_ns)
