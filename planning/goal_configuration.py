"""Start and goal configurations (Bac 2015 §2.3.2).

The goal is an IK solution of the harvest pose at end-effector azimuth φ_EE that is collision-free;
among the free solutions the one nearest the start configuration is kept (the shortest joint move).
Bac 2015 also uses a fixed start configuration, collision-free for all fruit: :func:`home_configuration`.
:func:`find_goal` tries one azimuth at one rail position (any CollisionChecker, e.g. FCL); Bac's search
over 13 or 36 azimuths × 8 robot positions, minimising φ_Dev (Eq. 1), is :mod:`harvest.planning.goal_search`.
"""
from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from harvest.core.header import Header
from harvest.mapping.types import FruitPrimitive
from harvest.planning.arm_model import ArmModel
from harvest.planning.chain import chain_of
from harvest.planning.collision import CollisionChecker, CollisionReport
from harvest.planning.harvest_pose import harvest_pose
from harvest.planning.ik import IkConfig, solve_ik
from harvest.planning.platform import world_T_base
from harvest.planning.types import GoalConfiguration, GoalStatus

__all__ = ["GoalConfig", "home_configuration", "find_goal", "phi_dev"]

log = logging.getLogger(__name__)

#: Home / start configuration (q1 m, q2..q9 deg): the arm folded back over the lift, in the vertical
#: plane of the rail (world y ≈ 0), the end effector pointing back along −x at ≈ 1.25 m. Chosen so it is
#: self-collision-free with ≥ 2.5 cm to spare (checked with every box 5 cm fatter) and so that no part
#: reaches past world y = 0.05 m, far from the row (stems at y ≈ 0.55–0.75 m).
_HOME_Q1 = 0.0
_HOME_DEG = (0.0, 120.0, -45.0, -15.0, 0.0, 0.0, 0.0, 0.0)


def phi_dev(phi_fruit: float | np.ndarray, phi_ee: float | np.ndarray) -> np.ndarray:
    """Bac 2015 Eq. 1, φ_Dev = |φ_Fruit − φ_EE|, as the angular distance wrapped to [0, π] (rad)."""
    d = np.mod(np.asarray(phi_fruit) - np.asarray(phi_ee) + np.pi, 2 * np.pi) - np.pi
    return np.abs(d)


def home_configuration(arm: ArmModel) -> np.ndarray:
    """The fixed start configuration (9,) for every fruit (see ``_HOME_DEG``), clipped to the limits."""
    q = np.concatenate(([_HOME_Q1], np.deg2rad(_HOME_DEG)))
    if not arm.within_limits(q):
        raise ValueError("home_configuration: the home pose lies outside this arm's joint limits")
    q.flags.writeable = False
    return q


@dataclass(frozen=True, slots=True)
class GoalConfig:
    """Goal search settings. ``standoff`` (m): gap between TCP and fruit surface in the pre-grasp pose."""

    phi_ee: float = 0.0         # rad, end-effector azimuth (0 = straight into the row)
    standoff: float = 0.02      # m
    n_seeds: int = 16           # random IK starts after the start configuration (more: more solutions, slower)
    ik: IkConfig = field(default_factory=IkConfig)


def _collision_summary(reports: list[CollisionReport]) -> str:
    """'STEM 3 (4), self link3–ee (2)': what the colliding IK solutions hit, most frequent first."""
    tally: Counter[str] = Counter()
    for r in reports:
        hit = {str(c.obstacle) for c in r.environment} | {f"self {c.link_a}–{c.link_b}" for c in r.self_contacts}
        tally.update(hit)
    return ", ".join(f"{k} ({n})" for k, n in tally.most_common())


def find_goal(arm: ArmModel, scene_checker: CollisionChecker, fruit: FruitPrimitive, rail_position: float,
              rng: np.random.Generator, config: GoalConfig | None = None,
              start: np.ndarray | None = None, stamp_ns: int = 0) -> GoalConfiguration:
    """A collision-free goal configuration for harvesting ``fruit`` from ``rail_position`` (m).

    ``scene_checker`` must check against a scene that excludes the target fruit and be posed at the same
    rail position. ``start`` (default: home) seeds the IK first and ranks the free solutions (nearest,
    max-norm in joint space, first). Status OUT_OF_REACH when IK converges from no seed, ALL_COLLIDE when
    every solution collides; ``reason`` then names the obstacles hit.
    """
    cfg = config if config is not None else GoalConfig()
    q_start = home_configuration(arm) if start is None else np.asarray(start, dtype=float)
    header = Header(stamp_ns, "world")
    deviation = float(phi_dev(fruit.azimuth, cfg.phi_ee))
    target = harvest_pose(fruit, cfg.phi_ee, cfg.standoff)
    ik = solve_ik(chain_of(arm), target, world_T_base(rail_position), rng, cfg.n_seeds, cfg.ik, seeds=q_start[None, :])

    def result(status: GoalStatus, q: np.ndarray, reason: str) -> GoalConfiguration:
        return GoalConfiguration(header, fruit.instance, status, q, cfg.phi_ee, deviation, float(rail_position), reason)

    if not ik.found:
        reason = (f"no IK solution for fruit {fruit.instance} at φ_EE={cfg.phi_ee:.3f} rad from rail "
                  f"{rail_position:.3f} m ({ik.seeds_tried} seeds; closest {ik.best_position_error * 1000:.0f} mm, "
                  f"{ik.best_rotation_error:.3f} rad off)")
        log.info(reason)
        return result(GoalStatus.OUT_OF_REACH, np.empty(0), reason)

    reports = [scene_checker.check(q) for q in ik.solutions]
    free = [r.q for r in reports if r.free]
    if not free:
        reason = (f"all {len(reports)} IK solutions for fruit {fruit.instance} collide: "
                  f"{_collision_summary(reports)}")
        log.info(reason)
        return result(GoalStatus.ALL_COLLIDE, np.empty(0), reason)

    dist = [float(np.max(np.abs(q - q_start))) for q in free]
    best = np.array(free[int(np.argmin(dist))], dtype=float)
    reason = f"{len(free)} of {len(reports)} IK solutions free; nearest to start kept"
    return result(GoalStatus.FOUND, best, reason)
