"""The region-guided planner of Chen et al. 2023 (Algorithms 1 and 2), as an OMPL planner.

The workspace around the start and goal end-effector positions is cut into a uniform grid of regions
(§2.1). Dijkstra over the region graph gives an expected exploration order from R_start to R_goal,
with region weights built from FREEVOL (share of collision-free random configurations whose TCP falls
in the region), COV (fine cells of the region holding roadmap vertices), CONN (roadmap edges joining
the region to others) and SEL (how often the region was sampled). Configurations are drawn by
workspace-guided sampling (Algorithm 2): a point in a region of the order, inverse kinematics from the
roadmap vertex nearest to it in the workspace, kept when valid and close enough in joint space. A
roadmap connects them; when coverage and connectivity stop growing, the region where the search is
stuck is weighted up (configuration-space feedback, §2.2.2) and a new order is computed.

Deviations, all named in ``RegionGuidedConfig``: the paper gives no values for p1, p2, c1, c2, the
sample budget, α or the weight formula, so those are our choices; IK is position-only (the redundant
arm keeps its orientation free) rather than a uniform SO(3) sample, since random orientations make
most workspace samples unreachable for a harvesting arm; Algorithm 2 line 15 rejects a sample
*closer* than α to its nearest vertex while the text of §2.2.1 bounds the *largest* joint change: we
do both (a minimum and a maximum distance).
"""
from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np
from ompl import base as ob
from ompl import geometric as og
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from harvest.planning.arm_model import ArmModel
from harvest.planning.collision import CollisionChecker
from harvest.planning.ik import position_ik_towards
from harvest.planning.kinematics import fk_tcp_position
from harvest.planning.ompl_setup import state_of
from harvest.planning.python_planner import PythonPlanner, RunSettings, plan_with
from harvest.planning.smoothing import segment_free_batched
from harvest.planning.types import PlanResult

__all__ = ["RegionGuidedConfig", "WorkspaceGrid", "RegionGuidedPlanner", "plan_region_guided"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class RegionGuidedConfig:
    """Settings of the region-guided planner. Chen 2023 gives the structure, not these numbers (ASSUMPTION
    unless a section is cited).

    granularity: regions per workspace axis; Chen 2023 §3.3 finds 3–6 best, time rising beyond 6.
    workspace_margin_m: the grid box is the start/goal TCP box grown by this much on every side.
    p1: probability of a random exploration order instead of the weighted one (Alg. 1 line 5).
    p2: probability of abandoning an order once an iteration adds neither coverage nor connectivity
        (Alg. 1 line 19); small, since single stalled iterations are common.
    c1, c2: coverage and connectivity gains at or below which an iteration counts as stalled (Alg. 1 l.17).
    n_max: guided samples per exploration order (Alg. 1 line 11).
    freevol_samples: random configurations for the initial FREEVOL weights (§2.1 (2)).
    fine_cells: coverage mesh cells per region axis for COV (§2.1 (1)).
    alpha_min, alpha_max: joint-space distance (rad) a guided sample must keep from, and may move from,
        its nearest vertex (Alg. 2 line 15 and §2.2.1).
    connect_k, connect_radius: roadmap edges tried from each new vertex (k nearest within the radius).
    stall_penalty: factor on the weight of the region the search could not enter (§2.2.2 "significantly").
    ik_iterations, ik_tolerance_m: position-only damped-least-squares IK budget and acceptance.
    null_space_gain: pull of the arm's redundancy towards the goal configuration during IK (0 = none).
    uniform_fraction: share of unguided samples (an RRT step towards a uniform random configuration),
        which keeps the planner probabilistically complete when the guidance leads into a dead end.
    motion_resolution: joint-space step of edge checks (rad or m); equal to the final dense check, so a
        roadmap path never fails it.
    max_iterations: the budget, in samples (guided and unguided): spent, the planner gives up (TIMEOUT,
        and the pipeline's fallback takes over). About 2 s on an idle core of this machine; a budget in
        samples, not seconds, so that the same seed plans the same path on an idle machine or a busy one.
    timeout_s: the wall-clock safety cap; hitting it first is reported in the reason (the result then
        depends on the machine's load).
    simplify, shortcut_attempts: shorten the found path by random shortcutting (Chen 2023 §3.2 smooths
        every planner's path with it), batched on the planner's checker.
    """

    granularity: int = 6
    workspace_margin_m: float = 0.3
    p1: float = 0.1
    p2: float = 0.05
    c1: int = 0
    c2: int = 0
    n_max: int = 60
    freevol_samples: int = 600
    fine_cells: int = 3
    alpha_min: float = 0.05
    alpha_max: float = 0.8
    connect_k: int = 4
    connect_radius: float = 2.0
    stall_penalty: float = 4.0
    ik_iterations: int = 25
    null_space_gain: float = 0.3
    uniform_fraction: float = 0.1
    ik_tolerance_m: float = 0.01
    motion_resolution: float = 0.01
    max_iterations: int = 3000
    timeout_s: float = 10.0
    final_check_resolution: float = 0.01
    simplify: bool = True
    shortcut_attempts: int = 60

    def __post_init__(self):
        if not 2 <= self.granularity <= 12:
            raise ValueError(f"RegionGuidedConfig.granularity: Chen 2023 §3.3 spans 2..12, got {self.granularity}")
        for f in ("p1", "p2"):
            if not 0.0 <= getattr(self, f) <= 1.0:
                raise ValueError(f"RegionGuidedConfig.{f}: a probability in [0, 1], got {getattr(self, f)}")
        for f in ("timeout_s", "motion_resolution", "final_check_resolution", "alpha_max", "connect_radius"):
            if not getattr(self, f) > 0:
                raise ValueError(f"RegionGuidedConfig.{f}: must be > 0, got {getattr(self, f)}")
        if int(self.max_iterations) < 1:
            raise ValueError(f"RegionGuidedConfig.max_iterations: must be >= 1, got {self.max_iterations}")


class WorkspaceGrid:
    """Uniform decomposition of a box into g×g×g regions (Chen 2023 §2.1) with 6-neighbour adjacency."""

    def __init__(self, lower: np.ndarray, upper: np.ndarray, granularity: int):
        self.lower = np.asarray(lower, float)
        self.upper = np.asarray(upper, float)
        self.g = int(granularity)
        self.cell = (self.upper - self.lower) / self.g
        self.n = self.g ** 3
        # Directed 6-neighbour edges (src → dst) of the region graph, built once.
        ijk = np.stack(np.unravel_index(np.arange(self.n), (self.g,) * 3), axis=1)
        src, dst = [], []
        for step in np.vstack([np.eye(3, dtype=np.int64), -np.eye(3, dtype=np.int64)]):
            nb = ijk + step
            ok = np.all((nb >= 0) & (nb < self.g), axis=1)
            src.append(np.flatnonzero(ok))
            dst.append(np.ravel_multi_index(tuple(nb[ok].T), (self.g,) * 3))
        self._src, self._dst = np.concatenate(src), np.concatenate(dst)

    def locate(self, points: np.ndarray) -> np.ndarray:
        """LocateRegion: region index of each point (N, 3); -1 outside the box."""
        points = np.atleast_2d(points)
        idx = np.floor((points - self.lower) / self.cell).astype(np.int64)
        inside = np.all((idx >= 0) & (idx < self.g), axis=1)
        flat = (idx[:, 0] * self.g + idx[:, 1]) * self.g + idx[:, 2]
        return np.where(inside, flat, -1)

    def ijk(self, region: int) -> tuple[int, int, int]:
        return region // (self.g * self.g), (region // self.g) % self.g, region % self.g

    def neighbours(self, region: int) -> list[int]:
        """The (up to 6) regions sharing a face with ``region``."""
        return self._dst[self._src == region].tolist()

    def box(self, region: int) -> tuple[np.ndarray, np.ndarray]:
        lo = self.lower + np.array(self.ijk(region)) * self.cell
        return lo, lo + self.cell

    def shortest_order(self, start: int, goal: int, weight: np.ndarray, blocked: np.ndarray) -> list[int]:
        """Dijkstra over regions (``scipy.sparse.csgraph``), edge cost = mean weight of its ends; blocked
        regions other than the goal are never entered.

        Returns the region sequence start..goal, or [] when the goal cannot be reached.
        """
        enter = ~np.asarray(blocked, bool)
        enter[goal] = True
        keep = enter[self._dst]
        src, dst = self._src[keep], self._dst[keep]
        cost = 0.5 * (weight[src] + weight[dst])
        graph = csr_matrix((cost, (src, dst)), shape=(self.n, self.n))
        dist, prev = dijkstra(graph, directed=True, indices=start, return_predecessors=True)
        if not np.isfinite(dist[goal]):
            return []
        order = [goal]
        while order[-1] != start:
            order.append(int(prev[order[-1]]))
        return order[::-1]


class _Roadmap:
    """Vertices (joint vectors and TCP positions), edges, and the connected component of each vertex."""

    def __init__(self, n_joints: int):
        self.q = np.zeros((0, n_joints))
        self.tcp = np.zeros((0, 3))
        self.region = np.zeros(0, np.int64)
        self.component = np.zeros(0, np.int64)
        self._edges: list[tuple[int, int, float]] = []

    def __len__(self) -> int:
        return len(self.component)

    def add(self, q: np.ndarray, tcp: np.ndarray, region: int) -> int:
        v = len(self)
        self.q = np.vstack([self.q, q])
        self.tcp = np.vstack([self.tcp, tcp])
        self.region = np.append(self.region, region)
        self.component = np.append(self.component, v)   # a component of its own
        return v

    def connected(self, a: int, b: int) -> bool:
        return bool(self.component[a] == self.component[b])

    def connect(self, a: int, b: int, cost: float) -> None:
        self._edges.append((a, b, cost))
        ca, cb = self.component[a], self.component[b]
        if ca != cb:
            self.component[self.component == cb] = ca      # merge: relabel b's component (vectorised)

    def path(self, a: int, b: int) -> list[int]:
        """Shortest (joint-space length) vertex path a → b over the roadmap edges (``scipy.sparse.csgraph``)."""
        i, j, c = (np.array(x) for x in zip(*self._edges))
        # csgraph reads a stored zero as "no edge": two coincident vertices still join at a tiny cost.
        graph = csr_matrix((np.maximum(c, 1e-12), (i, j)), shape=(len(self), len(self)))
        _, prev = dijkstra(graph, directed=False, indices=a, return_predecessors=True)
        out = [b]
        while out[-1] != a:
            out.append(int(prev[out[-1]]))
        return out[::-1]


class RegionGuidedPlanner(PythonPlanner):
    """Chen 2023 Algorithm 1 over an OMPL RealVectorStateSpace of the arm's joints."""

    def __init__(self, si: ob.SpaceInformation, arm: ArmModel, checker: CollisionChecker,
                 rng: np.random.Generator, config: RegionGuidedConfig = RegionGuidedConfig()):
        super().__init__(si, "RegionGuided", arm, checker, rng, config)

    # -- helpers --------------------------------------------------------------------------------------
    def _tcp(self, q: np.ndarray) -> np.ndarray:
        return fk_tcp_position(self.arm, self.ws, q)

    def _ik_towards(self, seed: np.ndarray, target: np.ndarray, q_ref: np.ndarray) -> np.ndarray:
        """The IK projection of the workspace sample, cut to the largest joint change of §2.2.1."""
        c = self.config
        return position_ik_towards(self.chain, seed, target, q_ref, iterations=c.ik_iterations,
                                   tolerance_m=c.ik_tolerance_m, null_space_gain=c.null_space_gain,
                                   max_move=c.alpha_max)

    def describe(self, found: bool) -> str:
        st = self.stats
        if not found:
            why = (f"the wall-clock cap of {self.config.timeout_s:g} s hit first" if st.get("wall_clock_cap_hit")
                   else f"the budget of {self.config.max_iterations} samples spent")
            return f"{why}: {st.get('iterations', 0)} samples, {st.get('orders', 0)} orders"
        return (f"{st['vertices']} roadmap vertices from {st['iterations']} guided samples, "
                f"{st['orders']} exploration orders")

    # -- Algorithm 1 ----------------------------------------------------------------------------------
    def solve(self, ptc) -> ob.PlannerStatus:
        c = self.config
        t0 = time.perf_counter()
        pdef = self.getProblemDefinition()
        n = self.arm.nq
        q_start, q_goal = self.query()
        p_start, p_goal = self._tcp(q_start), self._tcp(q_goal)
        grid = WorkspaceGrid(np.minimum(p_start, p_goal) - c.workspace_margin_m,
                             np.maximum(p_start, p_goal) + c.workspace_margin_m, c.granularity)
        r_start, r_goal = (int(r) for r in grid.locate(np.stack([p_start, p_goal])))

        # FREEVOL (§2.1 (2)): valid share of random configurations whose TCP falls in each region.
        total = np.zeros(grid.n)
        valid = np.zeros(grid.n)
        qs = self.rng.uniform(self.arm.lower, self.arm.upper, size=(c.freevol_samples, n))
        tcps = np.array([self._tcp(q) for q in qs])
        regions = grid.locate(tcps)
        inside = regions >= 0
        free = np.zeros(len(qs), bool)
        free[inside] = self.checker.check_batch(qs[inside])
        np.add.at(total, regions[inside], 1)
        np.add.at(valid, regions[free], 1)
        freevol = (valid + 1.0) / (total + 2.0)          # Laplace prior: unsampled regions are uncertain
        blocked = (total >= 3) & (valid == 0)            # sampled and never free: an obstacle region
        penalty = np.ones(grid.n)
        sel = np.zeros(grid.n)
        conn = np.zeros(grid.n)
        covered: set[tuple[int, int, int]] = set()

        rm = _Roadmap(n)
        v_start = rm.add(q_start, p_start, r_start)
        v_goal = rm.add(q_goal, p_goal, r_goal)
        fine = grid.cell / c.fine_cells

        def weights() -> np.ndarray:
            # Low FREEVOL, stall penalties and repeated selection raise a region's cost; coverage and
            # connectivity already achieved lower it (§2.1: the four indicators).
            cov = np.zeros(grid.n)
            for cell in covered:
                r = grid.locate(grid.lower + (np.array(cell) + 0.5) * fine)[0]
                if r >= 0:
                    cov[r] += 1
            gain = 1.0 + 0.5 * (cov / c.fine_cells ** 3) + 0.5 * np.minimum(conn, 10) / 10
            return penalty * (1.0 + sel / c.n_max) / (freevol * gain)

        def add_vertex(q: np.ndarray, p: np.ndarray, region: int) -> int:
            v = rm.add(q, p, region)
            covered.add(tuple(np.floor((p - grid.lower) / fine).astype(int)))
            d = np.linalg.norm(rm.q[:-1] - q, axis=1)
            roots = rm.component[:-1]
            # k nearest overall, then the nearest few of the start's and the goal's components if the
            # new vertex is not already in them: the two trees must meet (roadmap query RM.ispath).
            tried: list[int] = [int(w) for w in np.argsort(d)[:c.connect_k]]
            for target_root in (rm.component[v_start], rm.component[v_goal]):
                members = np.flatnonzero(roots == target_root)
                tried += [int(w) for w in members[np.argsort(d[members])[:3]]]
            for w in dict.fromkeys(tried):
                if d[w] > c.connect_radius or rm.connected(w, v):
                    continue   # too far, or already connected: an extra edge is not worth its check
                if segment_free_batched(self.checker, rm.q[w], q, c.motion_resolution):
                    rm.connect(w, v, float(d[w]))
                    if rm.region[w] != region and region >= 0 and rm.region[w] >= 0:
                        conn[region] += 1
                        conn[rm.region[w]] += 1
            return v

        # The straight line first: in sparse scenes there is nothing to guide.
        if segment_free_batched(self.checker, q_start, q_goal, c.motion_resolution):
            rm.connect(v_start, v_goal, float(np.linalg.norm(q_goal - q_start)))
        iterations, orders, samples_kept = 0, 0, 0
        capped = False
        while (not rm.connected(v_start, v_goal) and not ptc() and iterations < c.max_iterations
               and not (capped := time.perf_counter() - t0 >= c.timeout_s)):
            w = weights()
            if self.rng.random() < c.p1:      # random exploration order (Alg. 1 line 6)
                w = w * self.rng.uniform(0.2, 5.0, size=grid.n)
            order = grid.shortest_order(r_start, r_goal, w, blocked)
            orders += 1
            if not order:
                blocked[:] = False            # the grid is cut off: forget the blocking and explore freely
                continue
            prev_cov, prev_con = len(covered), float(conn.sum())
            for _ in range(c.n_max):
                iterations += 1
                if self.rng.random() < c.uniform_fraction:
                    # Unguided exploration keeps the planner probabilistically complete when the
                    # workspace guidance points into a dead end: an RRT-style step to a random q.
                    q_rand = self.rng.uniform(self.arm.lower, self.arm.upper)
                    near = int(np.argmin(np.linalg.norm(rm.q - q_rand, axis=1)))
                    d = q_rand - rm.q[near]
                    q = rm.q[near] + d * min(1.0, c.alpha_max / max(float(np.linalg.norm(d)), 1e-12))
                else:
                    region = order[int(self.rng.integers(len(order)))]
                    sel[region] += 1
                    lo, hi = grid.box(region)
                    target = self.rng.uniform(lo, hi)                        # Alg. 2 lines 1–4
                    near = int(np.argmin(np.linalg.norm(rm.tcp - target, axis=1)))   # FindNearestInW
                    q = self._ik_towards(rm.q[near], target, q_goal)         # IK, seeded at the nearest vertex
                step = float(np.linalg.norm(q - rm.q[near]))
                if c.alpha_min <= step and self.checker.is_free(q):
                    p = self._tcp(q)
                    add_vertex(q, p, int(grid.locate(p)[0]))
                    samples_kept += 1
                if rm.connected(v_start, v_goal) or iterations >= c.max_iterations or ptc():
                    break
                if time.perf_counter() - t0 >= c.timeout_s:
                    capped = True
                    break
                cov_gain, con_gain = len(covered) - prev_cov, float(conn.sum()) - prev_con
                prev_cov, prev_con = len(covered), float(conn.sum())
                if cov_gain <= c.c1 and con_gain <= c.c2 and self.rng.random() < c.p2:
                    # Feedback (§2.2.2): the first region of the order the start's component has not
                    # reached is where the search is stuck; make it costly and re-plan the order.
                    reached = set(rm.region[rm.component == rm.component[v_start]].tolist())
                    stuck = next((r for r in order if r not in reached), order[-1])
                    penalty[stuck] *= c.stall_penalty
                    break
        log.debug("kept %d, vertices %d, components %d", samples_kept, len(rm), len(np.unique(rm.component)))
        self.stats = {"iterations": iterations, "orders": orders, "vertices": len(rm),
                      "samples_kept": samples_kept, "time_s": time.perf_counter() - t0,
                      "wall_clock_cap_hit": capped}
        if not rm.connected(v_start, v_goal):
            return ob.PlannerStatus(ob.PlannerStatus.TIMEOUT)
        path = og.PathGeometric(self.si_)
        for v in rm.path(v_start, v_goal):
            path.append(state_of(self.si_, rm.q[v]))
        pdef.addSolutionPath(path)
        return ob.PlannerStatus(ob.PlannerStatus.EXACT_SOLUTION)


def plan_region_guided(arm: ArmModel, checker: CollisionChecker, start: np.ndarray, goal: np.ndarray,
                       rng: np.random.Generator, config: RegionGuidedConfig = RegionGuidedConfig(),
                       stamp_ns: int = 0) -> PlanResult:
    """A collision-free joint path from ``start`` to ``goal`` by the region-guided planner (same checker,
    smoother and dense final check as the baselines)."""
    c = config
    run = RunSettings("region-guided planner", c.timeout_s, c.motion_resolution, c.final_check_resolution,
                      c.simplify, c.shortcut_attempts)
    return plan_with(lambda si: RegionGuidedPlanner(si, arm, checker, rng, c), arm, checker, start, goal, rng, run,
                     stamp_ns)
