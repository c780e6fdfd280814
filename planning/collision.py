"""Collision checking of arm configurations: one interface, an FCL reference back end.

Bac 2015 §2.3.1 checks the link bounding boxes against the cylinders of wires, stems and fruit, and the
links against each other except for pairs that can never collide (1–3, 5–9, 6–9, 7–9). ``FclChecker``
does the same with exact box–cylinder and box–box tests in FCL (no sphere octree; add a margin with
``CollisionSceneConfig.inflation`` instead of Bac's ≤ 4 mm sphere safety zone).
"""
from __future__ import annotations

import abc
import logging
from dataclasses import dataclass

import fcl
import numpy as np

from mapping.collision_scene import CollisionScene, ObstacleId
from planning.crops_arm import ArmModel, link_poses, make_workspace, world_T_base

__all__ = ["EnvironmentContact", "SelfContact", "CollisionReport", "CollisionChecker", "FclChecker",
           "interpolate_segment"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class EnvironmentContact:
    """A link box touching an obstacle of the scene."""

    link: str
    obstacle: ObstacleId

    def __str__(self) -> str:
        return f"{self.link} collides with {self.obstacle}"


@dataclass(frozen=True, slots=True)
class SelfContact:
    """Two link boxes of the arm touching each other."""

    link_a: str
    link_b: str

    def __str__(self) -> str:
        return f"self-collision {self.link_a}–{self.link_b}"


@dataclass(frozen=True, slots=True)
class CollisionReport:
    """All contacts of one configuration; ``free`` when there are none."""

    q: np.ndarray                                   # (n,) the configuration checked
    environment: tuple[EnvironmentContact, ...]
    self_contacts: tuple[SelfContact, ...]

    @property
    def free(self) -> bool:
        return not self.environment and not self.self_contacts

    @property
    def reason(self) -> str:
        """Human text: 'free' or the contacts, e.g. 'ee collides with STEM 3; self-collision link3–ee'."""
        if self.free:
            return "free"
        return "; ".join(str(c) for c in (*self.environment, *self.self_contacts))


def interpolate_segment(q_a: np.ndarray, q_b: np.ndarray, resolution: float) -> np.ndarray:
    """Configurations from q_a to q_b (both included), no joint moving more than ``resolution`` per step.

    Returns (S, n) with S = ceil(max_j |q_b,j − q_a,j| / resolution) + 1 >= 2.
    """
    if not resolution > 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    q_a = np.asarray(q_a, dtype=float)
    q_b = np.asarray(q_b, dtype=float)
    steps = max(1, int(np.ceil(np.max(np.abs(q_b - q_a)) / resolution - 1e-12)))
    t = np.linspace(0.0, 1.0, steps + 1)[:, None]
    return q_a + t * (q_b - q_a)


class CollisionChecker(abc.ABC):
    """What planners need from a collision checker: per configuration, batched, and per segment."""

    @abc.abstractmethod
    def is_free(self, q: np.ndarray) -> bool:
        """True when configuration ``q`` (n,) collides with nothing (stops at the first contact)."""

    @abc.abstractmethod
    def check(self, q: np.ndarray) -> CollisionReport:
        """Every contact of configuration ``q``, naming obstacle class / instance or link pair."""

    def check_batch(self, qs: np.ndarray) -> np.ndarray:
        """(M,) bool, True where the configuration of row i of ``qs`` (M, n) is free."""
        qs = np.atleast_2d(np.asarray(qs, dtype=float))
        return np.fromiter((self.is_free(q) for q in qs), dtype=bool, count=len(qs))

    def segment_free(self, q_a: np.ndarray, q_b: np.ndarray, resolution: float = 0.01) -> bool:
        """True when every configuration on the straight joint-space segment, sampled so that no joint
        moves more than ``resolution`` (rad or m) between samples, is free. Endpoints included."""
        qs = interpolate_segment(q_a, q_b, resolution)
        # Midpoint-first order finds a blocked segment sooner than a sweep from one end.
        order = _bisection_order(len(qs))
        return all(self.is_free(qs[i]) for i in order)

    def path_free(self, path: np.ndarray, resolution: float = 0.01) -> bool:
        """``segment_free`` over consecutive waypoints of ``path`` (K, n)."""
        path = np.asarray(path, dtype=float)
        return all(self.segment_free(path[i], path[i + 1], resolution) for i in range(len(path) - 1))


def _bisection_order(n: int) -> list[int]:
    """Indices 0..n-1, endpoints first, then midpoints of ever finer halvings."""
    order = [0, n - 1] if n > 1 else [0]
    seen = set(order)
    queue = [(0, n - 1)]
    while queue:
        lo, hi = queue.pop(0)
        if hi - lo < 2:
            continue
        mid = (lo + hi) // 2
        if mid not in seen:
            seen.add(mid)
            order.append(mid)
        queue.append((lo, mid))
        queue.append((mid, hi))
    return order


class FclChecker(CollisionChecker):
    """FCL reference checker: the arm's link boxes at a rail position against a CollisionScene.

    Not thread-safe (it owns a pinocchio workspace and FCL objects that it moves); one per thread.
    """

    def __init__(self, arm: ArmModel, scene: CollisionScene, rail_position: float, self_collision: bool = True):
        self.arm = arm
        self.scene = scene
        self.rail_position = float(rail_position)
        self.self_collision = self_collision
        self.world_T_base = world_T_base(self.rail_position)
        self._ws = make_workspace(arm)
        self._geoms = [fcl.Box(*b.size) for b in arm.link_boxes]
        self._objs = [fcl.CollisionObject(g, fcl.Transform()) for g in self._geoms]
        self._link_of_geom = {id(g): b.name for g, b in zip(self._geoms, arm.link_boxes)}
        self._pairs = arm.self_collision_pairs
        self.n_checks = 0

    def _pose_links(self, q: np.ndarray) -> None:
        world_T_box = self.world_T_base @ link_poses(self.arm, self._ws, q)
        for obj, t in zip(self._objs, world_T_box):
            obj.setTransform(fcl.Transform(t[:3, :3], t[:3, 3]))

    def is_free(self, q: np.ndarray) -> bool:
        self.n_checks += 1
        self._pose_links(q)
        request = fcl.CollisionRequest(num_max_contacts=1)
        data = fcl.CollisionData(request, fcl.CollisionResult())
        manager = self.scene.manager
        for obj in self._objs:
            manager.collide(obj, data, _stop_at_first)
            if data.result.is_collision:
                return False
        if self.self_collision:
            objs = self._objs
            for i, j in self._pairs:
                result = fcl.CollisionResult()
                if fcl.collide(objs[i], objs[j], request, result):
                    return False
        return True

    def check(self, q: np.ndarray) -> CollisionReport:
        q = np.array(q, dtype=float)
        self.n_checks += 1
        self._pose_links(q)
        env: list[EnvironmentContact] = []
        request = fcl.CollisionRequest(num_max_contacts=1)
        for obj, box in zip(self._objs, self.arm.link_boxes):
            data = fcl.CollisionData(fcl.CollisionRequest(num_max_contacts=100000), fcl.CollisionResult())
            self.scene.manager.collide(obj, data, _collect_all)
            seen: set[ObstacleId] = set()
            for c in data.result.contacts:
                geom = c.o1 if self.scene.owns(c.o1) else c.o2
                oid = self.scene.identify(geom)
                if oid not in seen:
                    seen.add(oid)
                    env.append(EnvironmentContact(box.name, oid))
        selfc: list[SelfContact] = []
        if self.self_collision:
            boxes = self.arm.link_boxes
            for i, j in self._pairs:
                if fcl.collide(self._objs[i], self._objs[j], request, fcl.CollisionResult()):
                    selfc.append(SelfContact(boxes[i].name, boxes[j].name))
        q.flags.writeable = False
        return CollisionReport(q, tuple(env), tuple(selfc))


def _stop_at_first(o1: fcl.CollisionObject, o2: fcl.CollisionObject, data: fcl.CollisionData) -> bool:
    if data.done:
        return True
    fcl.collide(o1, o2, data.request, data.result)
    data.done = data.result.is_collision
    return data.done


def _collect_all(o1: fcl.CollisionObject, o2: fcl.CollisionObject, data: fcl.CollisionData) -> bool:
    fcl.collide(o1, o2, data.request, data.result)
    return False
