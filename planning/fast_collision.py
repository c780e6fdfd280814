"""The fast batched collision checker: sphere octrees of the link boxes (Bac 2015 §2.3.1), in numba.

Each link box is covered by its sphere octree (:mod:`planning.sphere_octree`); spheres are tested
against the scene's cylinders (wires, stem segments, fruit) with an exact sphere–capped-cylinder test,
and against the spheres of the other links for self-collision (pairs of ``ArmModel.self_collision_pairs``,
i.e. without Bac's excluded pairs 1–3, 5–9, 6–9, 7–9). A child level is visited only where its parent
sphere collides (Bac 2015). Since the spheres cover their box and the cylinder test is exact, the
checker is conservative: whenever the FCL box reference (:class:`~planning.collision.FclChecker`) finds a
contact, so does this one; it may also report contacts up to the safety zone (≤ 4 mm) away.

Broad phase: the cylinders are grouped (up to ``group_size`` consecutive segments of one chain, one
fruit each) under bounding spheres sorted along world x; a link's root sphere only visits the groups in
its x window. The kernels take a rail mount per configuration, so a batch may mix robot positions, and
a fruit instance to ignore per configuration (the harvest target).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from enum import IntEnum

import numba
import numpy as np

from harvest.mapping.collision_scene import CollisionScene, ObstacleId, SceneCylinders
from harvest.perception.types import Label
from harvest.planning.chain import Chain, _mul, chain_of, joint_poses
from harvest.planning.collision import CollisionChecker, CollisionReport, EnvironmentContact, SelfContact
from harvest.planning.crops_arm import ArmModel, world_T_base
from harvest.planning.sphere_octree import SphereOctreeConfig, build_sphere_octree

__all__ = ["FastCheckerConfig", "HitKind", "FastScene", "FastArm", "FastChecker", "check_many"]

log = logging.getLogger(__name__)

#: Spheres are grown by this much (m) so that FCL's numerical tolerance on touching contacts can never
#: make FCL report a contact the spheres miss.
_EPS = 1e-6


class HitKind(IntEnum):
    """What the first contact found was: nothing, the environment, or another link."""

    FREE = 0
    ENVIRONMENT = 1
    SELF = 2


@dataclass(frozen=True, slots=True)
class FastCheckerConfig:
    """Sphere octree settings (Bac 2015 §2.3.1) and the broad phase's group size (segments per group)."""

    octree: SphereOctreeConfig = field(default_factory=SphereOctreeConfig)
    group_size: int = 6
    self_collision: bool = True
    self_budget: int = 4096


@dataclass(frozen=True)
class FastScene:
    """A CollisionScene's cylinders with a bounding-sphere broad phase, as flat arrays for the kernels."""

    cylinders: SceneCylinders
    group_x: np.ndarray       # (G,) sorted group centre x
    group_centre: np.ndarray  # (G, 3)
    group_radius: np.ndarray  # (G,)
    group_start: np.ndarray   # (G,) first member row in ``order``
    group_count: np.ndarray   # (G,)
    order: np.ndarray         # (N,) cylinder rows grouped
    max_group_radius: float
    # Uniform grid over the cylinders' world AABBs (the broad phase the kernels use): cell (ix, iy, iz) holds
    # ``cell_items[cell_start[c]:cell_start[c + 1]]``, c = (ix · ny + iy) · nz + iz, every cylinder whose
    # AABB (axis segment ± radius on every axis, a superset of the capped cylinder) meets the cell.
    seg_a: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))   # (N, 3) axis segment ends
    seg_b: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    aabb_lo: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3)
    aabb_hi: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    grid_origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    grid_dims: np.ndarray = field(default_factory=lambda: np.ones(3, np.int64))
    grid_cell: float = 0.1
    cell_start: np.ndarray = field(default_factory=lambda: np.zeros(2, np.int64))
    cell_items: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))

    @classmethod
    def from_scene(cls, scene: CollisionScene, group_size: int = 6, cell: float = 0.1) -> "FastScene":
        cyl = scene.cylinders()
        n = len(cyl.radius)
        groups: list[list[int]] = []
        k = 0
        while k < n:
            run = [k]
            while (len(run) < group_size and k + 1 < n and cyl.label[k + 1] == cyl.label[k]
                   and cyl.instance[k + 1] == cyl.instance[k] and cyl.label[k] != int(Label.FRUIT)):
                k += 1
                run.append(k)
            groups.append(run)
            k += 1
        centres = np.zeros((len(groups), 3))
        radii = np.zeros(len(groups))
        for g, run in enumerate(groups):
            ends = np.concatenate([cyl.centre[run] + cyl.axis[run] * cyl.half_length[run, None],
                                   cyl.centre[run] - cyl.axis[run] * cyl.half_length[run, None]])
            c = 0.5 * (ends.min(axis=0) + ends.max(axis=0))
            # A capped cylinder lies within `radius` of its axis segment, so this sphere bounds the group.
            radii[g] = float(np.max(np.linalg.norm(ends - c, axis=1) + np.concatenate([cyl.radius[run]] * 2)))
            centres[g] = c
        srt = np.argsort(centres[:, 0], kind="stable") if len(groups) else np.zeros(0, np.int64)
        order, start, count = [], [], []
        for g in srt:
            start.append(len(order))
            count.append(len(groups[g]))
            order.extend(groups[g])
        grid = _cylinder_grid(cyl, cell)
        return cls(cyl, np.ascontiguousarray(centres[srt, 0]), np.ascontiguousarray(centres[srt]), radii[srt],
                   np.array(start, np.int64), np.array(count, np.int64), np.array(order, np.int64),
                   float(radii.max()) if len(radii) else 0.0, *grid)


def _cylinder_grid(cyl: SceneCylinders, cell: float):
    """Segment ends, AABBs and the CSR cell lists of :class:`FastScene`'s broad-phase grid."""
    n = len(cyl.radius)
    a = np.ascontiguousarray(cyl.centre - cyl.axis * cyl.half_length[:, None]).reshape(n, 3)
    b = np.ascontiguousarray(cyl.centre + cyl.axis * cyl.half_length[:, None]).reshape(n, 3)
    lo = np.minimum(a, b) - cyl.radius[:, None]
    hi = np.maximum(a, b) + cyl.radius[:, None]
    if n == 0:
        return (a, b, lo.reshape(0, 3), hi.reshape(0, 3), np.zeros(3), np.ones(3, np.int64), float(cell),
                np.zeros(2, np.int64), np.zeros(0, np.int64))
    origin = lo.min(axis=0) - cell
    dims = np.maximum(1, np.ceil((hi.max(axis=0) + cell - origin) / cell).astype(np.int64))
    i0 = np.clip(np.floor((lo - origin) / cell).astype(np.int64), 0, dims - 1)
    i1 = np.clip(np.floor((hi - origin) / cell).astype(np.int64), 0, dims - 1)
    cells, items = [], []
    for k in range(n):
        gx, gy, gz = np.meshgrid(*(np.arange(i0[k, d], i1[k, d] + 1) for d in range(3)), indexing="ij")
        c = ((gx * dims[1] + gy) * dims[2] + gz).ravel()
        cells.append(c)
        items.append(np.full(len(c), k, np.int64))
    cells_a, items_a = np.concatenate(cells), np.concatenate(items)
    srt = np.argsort(cells_a, kind="stable")
    start = np.zeros(int(np.prod(dims)) + 1, np.int64)
    np.add.at(start, cells_a + 1, 1)
    return (a, b, np.ascontiguousarray(lo), np.ascontiguousarray(hi), origin, dims, float(cell),
            np.cumsum(start), np.ascontiguousarray(items_a[srt]))


@dataclass(frozen=True)
class FastArm:
    """An arm's chain and the concatenated sphere octrees of its link boxes."""

    arm: ArmModel
    chain: Chain
    box_root: np.ndarray       # (B,) root node index per box
    node_centre: np.ndarray    # (N, 3) in the box frame
    node_radius: np.ndarray    # (N,)
    node_first: np.ndarray     # (N,) global index of the first child
    node_count: np.ndarray     # (N,)
    pair_i: np.ndarray         # (P,) self-collision pairs (box indices)
    pair_j: np.ndarray
    safety_zone: float         # m, the largest over all boxes
    box_half: np.ndarray       # (B, 3) half edges of the link boxes
    node_half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # (N, 3) half edges of node boxes

    @property
    def box_bound(self) -> np.ndarray:
        """(B,) half diagonals: the radius of each link box's circumscribed sphere (m)."""
        return np.linalg.norm(self.box_half, axis=1)

    @classmethod
    def build(cls, arm: ArmModel, octree: SphereOctreeConfig | None = None) -> "FastArm":
        cfg = octree if octree is not None else SphereOctreeConfig()
        roots, cs, rs, fs, ns, hs = [], [], [], [], [], []
        offset = 0
        zone = 0.0
        for box in arm.link_boxes:
            t = build_sphere_octree(box.size, cfg)
            roots.append(offset)
            cs.append(t.centre)
            rs.append(t.radius + _EPS)
            fs.append(np.where(t.n_children > 0, t.first_child + offset, 0))
            ns.append(t.n_children)
            hs.append(t.half)
            offset += len(t.radius)
            zone = max(zone, t.safety_zone)
        pairs = np.array(arm.self_collision_pairs, np.int64).reshape(-1, 2)
        return cls(arm, chain_of(arm), np.array(roots, np.int64), np.ascontiguousarray(np.concatenate(cs)),
                   np.concatenate(rs), np.concatenate(fs).astype(np.int64), np.concatenate(ns).astype(np.int64),
                   np.ascontiguousarray(pairs[:, 0]), np.ascontiguousarray(pairs[:, 1]), zone,
                   np.array([0.5 * b.size for b in arm.link_boxes], float).reshape(-1, 3),
                   np.ascontiguousarray(np.concatenate(hs)))


# ---------------------------------------------------------------------------------------------------------
# kernels


@numba.njit(cache=True, inline="always")
def _sphere_cylinder(px, py, pz, r, oc, oa, oh, orad, k):
    """Exact: does the ball (p, r) touch the solid capped cylinder k?"""
    dx = px - oc[k, 0]
    dy = py - oc[k, 1]
    dz = pz - oc[k, 2]
    t = dx * oa[k, 0] + dy * oa[k, 1] + dz * oa[k, 2]
    rx = dx - t * oa[k, 0]
    ry = dy - t * oa[k, 1]
    rz = dz - t * oa[k, 2]
    rho = np.sqrt(rx * rx + ry * ry + rz * rz)
    da = abs(t) - oh[k]
    dr = rho - orad[k]
    da = da if da > 0.0 else 0.0
    dr = dr if dr > 0.0 else 0.0
    return da * da + dr * dr <= r * r


@numba.njit(cache=True, inline="always")
def _node_world(pose, nc, n, out):
    out[0] = pose[0, 0] * nc[n, 0] + pose[0, 1] * nc[n, 1] + pose[0, 2] * nc[n, 2] + pose[0, 3]
    out[1] = pose[1, 0] * nc[n, 0] + pose[1, 1] * nc[n, 1] + pose[1, 2] * nc[n, 2] + pose[1, 3]
    out[2] = pose[2, 0] * nc[n, 0] + pose[2, 1] * nc[n, 1] + pose[2, 2] * nc[n, 2] + pose[2, 3]


@numba.njit(cache=True)
def _box_hits_cylinder(pose, root, nc, nr, nf, nn, oc, oa, oh, orad, k, stack, p):
    """Octree descent of one box against cylinder k; True when a leaf sphere touches it."""
    top = 0
    stack[0] = root
    top = 1
    while top > 0:
        top -= 1
        n = stack[top]
        _node_world(pose, nc, n, p)
        if _sphere_cylinder(p[0], p[1], p[2], nr[n], oc, oa, oh, orad, k):
            if nn[n] == 0:
                return True
            for c in range(nf[n], nf[n] + nn[n]):
                stack[top] = c
                top += 1
    return False


@numba.njit(cache=True, inline="always")
def _relative_pose(pa, pb, r, ar):
    """B's pose in A's frame: rotation into ``r`` (3, 3), |r| + ε into ``ar``; returns the translation."""
    for i in range(3):
        for j in range(3):
            r[i, j] = pa[0, i] * pb[0, j] + pa[1, i] * pb[1, j] + pa[2, i] * pb[2, j]
            ar[i, j] = abs(r[i, j]) + 1e-9
    d0 = pb[0, 3] - pa[0, 3]
    d1 = pb[1, 3] - pa[1, 3]
    d2 = pb[2, 3] - pa[2, 3]
    return (pa[0, 0] * d0 + pa[1, 0] * d1 + pa[2, 0] * d2,
            pa[0, 1] * d0 + pa[1, 1] * d1 + pa[2, 1] * d2,
            pa[0, 2] * d0 + pa[1, 2] * d1 + pa[2, 2] * d2)


@numba.njit(cache=True)
def _obb_separated(pa, ha, pb, hb, grow, r, ar, t):
    """Separating-axis test of two boxes (poses (4,4), half extents (3,)) each grown by ``grow`` (m).

    ``r``, ``ar`` (3, 3) and ``t`` (3,) are scratch arrays (no allocation on the hot path).
    """
    t[0], t[1], t[2] = _relative_pose(pa, pb, r, ar)
    a0, a1, a2 = ha[0] + grow, ha[1] + grow, ha[2] + grow
    b0, b1, b2 = hb[0] + grow, hb[1] + grow, hb[2] + grow
    a = (a0, a1, a2)
    b = (b0, b1, b2)
    for i in range(3):
        if abs(t[i]) > a[i] + b0 * ar[i, 0] + b1 * ar[i, 1] + b2 * ar[i, 2]:
            return True
    for j in range(3):
        if abs(t[0] * r[0, j] + t[1] * r[1, j] + t[2] * r[2, j]) > a0 * ar[0, j] + a1 * ar[1, j] + a2 * ar[2, j] + b[j]:
            return True
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            ra = a[i1] * ar[i2, j] + a[i2] * ar[i1, j]
            rb = b[j1] * ar[i, j2] + b[j2] * ar[i, j1]
            if abs(t[i2] * r[i1, j] - t[i1] * r[i2, j]) > ra + rb:
                return True
    return False


@numba.njit(cache=True, inline="always")
def _slab(a, d, h, t0, t1):
    """Clip the parameter range [t0, t1] of a + t·d to the slab |x| <= h (empty: t0 > t1)."""
    if abs(d) < 1e-300:
        if abs(a) > h:
            return 1.0, 0.0
        return t0, t1
    inv = 1.0 / d
    ta = (-h - a) * inv
    tb = (h - a) * inv
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@numba.njit(cache=True, inline="always")
def _segment_meets_box(ax, ay, az, dx, dy, dz, hx, hy, hz):
    """Does the segment a + t·d, t in [0, 1] (box frame) meet the box |x_k| <= h_k? Exact slab clipping."""
    t0, t1 = _slab(ax, dx, hx, 0.0, 1.0)
    if t0 > t1:
        return False
    t0, t1 = _slab(ay, dy, hy, t0, t1)
    if t0 > t1:
        return False
    t0, t1 = _slab(az, dz, hz, t0, t1)
    return t0 <= t1


@numba.njit(cache=True, inline="always")
def _sat_rel(r, ar, tx, ty, tz, a0, a1, a2, b0, b1, b2):
    """Separating-axis test of box A (half edges a, at the origin, axis-aligned) and box B (half edges b,
    centre t, rotation r, ``ar`` = |r| + ε, in A's frame). True when separated."""
    if abs(tx) > a0 + b0 * ar[0, 0] + b1 * ar[0, 1] + b2 * ar[0, 2]:
        return True
    if abs(ty) > a1 + b0 * ar[1, 0] + b1 * ar[1, 1] + b2 * ar[1, 2]:
        return True
    if abs(tz) > a2 + b0 * ar[2, 0] + b1 * ar[2, 1] + b2 * ar[2, 2]:
        return True
    if abs(tx * r[0, 0] + ty * r[1, 0] + tz * r[2, 0]) > a0 * ar[0, 0] + a1 * ar[1, 0] + a2 * ar[2, 0] + b0:
        return True
    if abs(tx * r[0, 1] + ty * r[1, 1] + tz * r[2, 1]) > a0 * ar[0, 1] + a1 * ar[1, 1] + a2 * ar[2, 1] + b1:
        return True
    if abs(tx * r[0, 2] + ty * r[1, 2] + tz * r[2, 2]) > a0 * ar[0, 2] + a1 * ar[1, 2] + a2 * ar[2, 2] + b2:
        return True
    t = (tx, ty, tz)
    a = (a0, a1, a2)
    b = (b0, b1, b2)
    for i in range(3):
        i1 = (i + 1) % 3
        i2 = (i + 2) % 3
        for j in range(3):
            j1 = (j + 1) % 3
            j2 = (j + 2) % 3
            if abs(t[i2] * r[i1, j] - t[i1] * r[i2, j]) > (a[i1] * ar[i2, j] + a[i2] * ar[i1, j]
                                                           + b[j1] * ar[i, j2] + b[j2] * ar[i, j1]):
                return True
    return False


@numba.njit(cache=True)
def _boxes_touch(pose_a, root_a, pose_b, root_b, nc, nr, nf, nn, nh, zone, stack_a, stack_b, r, ar, budget):
    """Simultaneous octree descent of two boxes; True when two leaf spheres overlap (Bac 2015 §2.3.1).

    Works in A's box frame (B's nodes moved by the relative pose once per pair). A pair of nodes is
    descended when their spheres overlap and, for inner nodes, when their node boxes grown by the safety
    zone ``zone`` overlap: every leaf sphere lies within the zone of its ancestors' boxes, so that second
    test never prunes a pair with overlapping leaves below it; it only cuts the spheres' slack.
    Conservative work cap: after ``budget`` node-pair tests the pair is reported as touching.
    """
    t0x, t0y, t0z = _relative_pose(pose_a, pose_b, r, ar)
    stack_a[0] = root_a
    stack_b[0] = root_b
    top = 1
    tests = 0
    cap = len(stack_a) - 16
    while top > 0:
        tests += 1
        if tests > budget:
            return True
        top -= 1
        a = stack_a[top]
        b = stack_b[top]
        # centre of node b in A's frame, relative to node a's centre
        tx = t0x + r[0, 0] * nc[b, 0] + r[0, 1] * nc[b, 1] + r[0, 2] * nc[b, 2] - nc[a, 0]
        ty = t0y + r[1, 0] * nc[b, 0] + r[1, 1] * nc[b, 1] + r[1, 2] * nc[b, 2] - nc[a, 1]
        tz = t0z + r[2, 0] * nc[b, 0] + r[2, 1] * nc[b, 1] + r[2, 2] * nc[b, 2] - nc[a, 2]
        rr = nr[a] + nr[b]
        if tx * tx + ty * ty + tz * tz > rr * rr:
            continue
        la = nn[a] == 0
        lb = nn[b] == 0
        if la and lb:
            return True
        if _sat_rel(r, ar, tx, ty, tz, nh[a, 0] + zone, nh[a, 1] + zone, nh[a, 2] + zone,
                    nh[b, 0] + zone, nh[b, 1] + zone, nh[b, 2] + zone):
            continue
        if top + 32 > cap:
            return True          # stack full: conservative
        if lb or (not la and nr[a] >= nr[b]):
            for c in range(nf[a], nf[a] + nn[a]):
                stack_a[top] = c
                stack_b[top] = b
                top += 1
        else:
            for c in range(nf[b], nf[b] + nn[b]):
                stack_a[top] = a
                stack_b[top] = c
                top += 1
    return False


@numba.njit(cache=True)
def _check_kernel(qs, mounts, skip_fruit, fruit_label, self_collision,
                  parent, placement, axis, prismatic, box_joint, joint_T_box, box_root, box_half, box_bound, zone,
                  self_budget, nc, nr, nf, nn, nh, pair_i, pair_j,
                  seg_a, seg_b, aabb_lo, aabb_hi, grid_origin, grid_dims, cell, cell_start, cell_items,
                  oc, oa, oh, orad, olabel, oinst,
                  kind, hit_a, hit_b):
    nb = len(box_joint)
    poses = np.empty((len(parent), 4, 4))
    boxes = np.empty((nb, 4, 4))
    stack = np.empty(4096, np.int64)
    stack2 = np.empty(4096, np.int64)
    p = np.empty(3)
    sr = np.empty((3, 3))
    sar = np.empty((3, 3))
    st = np.empty(3)
    stamp = np.zeros(len(orad), np.int64)
    cur = 0
    gnx, gny, gnz = grid_dims[0], grid_dims[1], grid_dims[2]
    ox, oy, oz = grid_origin[0], grid_origin[1], grid_origin[2]
    inv_cell = 1.0 / cell
    for m in range(qs.shape[0]):
        joint_poses(parent, placement, axis, prismatic, mounts[m], qs[m], poses)
        for b in range(nb):
            _mul(poses[box_joint[b]], joint_T_box[b], boxes[b])
        kind[m] = 0
        hit_a[m] = -1
        hit_b[m] = -1
        found = False
        # Self-collision first (most random configurations that collide do so with themselves).
        if self_collision:
            for k in range(len(pair_i)):
                i = pair_i[k]
                j = pair_j[k]
                bi = boxes[i]
                bj = boxes[j]
                # Bounding spheres of the boxes grown by the safety zone: apart means no sphere can touch.
                ddx = bi[0, 3] - bj[0, 3]
                ddy = bi[1, 3] - bj[1, 3]
                ddz = bi[2, 3] - bj[2, 3]
                reach = box_bound[i] + box_bound[j] + 2.0 * zone
                if ddx * ddx + ddy * ddy + ddz * ddz > reach * reach:
                    continue
                # Exact box-box prefilter: the spheres lie within their box grown by its safety zone, so boxes
                # apart by more than both zones cannot have touching spheres; overlapping boxes (FCL's
                # contact) always do. Only the band in between needs the octree descent.
                if _obb_separated(bi, box_half[i], bj, box_half[j], zone, sr, sar, st):
                    continue
                if (not _obb_separated(bi, box_half[i], bj, box_half[j], 0.0, sr, sar, st)
                        or _boxes_touch(bi, box_root[i], bj, box_root[j], nc, nr, nf, nn, nh, zone, stack,
                                        stack2, sr, sar, self_budget)):
                    kind[m] = 2
                    hit_a[m] = i
                    hit_b[m] = j
                    found = True
                    break
        if found:
            continue
        skip = skip_fruit[m]
        for bb in range(nb):
            b = nb - 1 - bb          # end effector first: it is the link nearest the crop
            pose = boxes[b]
            hx, hy, hz = box_half[b, 0], box_half[b, 1], box_half[b, 2]
            tx, ty, tz = pose[0, 3], pose[1, 3], pose[2, 3]
            # world AABB of the box grown by the safety zone (it holds every leaf sphere)
            ex = abs(pose[0, 0]) * hx + abs(pose[0, 1]) * hy + abs(pose[0, 2]) * hz + zone
            ey = abs(pose[1, 0]) * hx + abs(pose[1, 1]) * hy + abs(pose[1, 2]) * hz + zone
            ez = abs(pose[2, 0]) * hx + abs(pose[2, 1]) * hy + abs(pose[2, 2]) * hz + zone
            ix0 = int(np.floor((tx - ex - ox) * inv_cell))
            ix1 = int(np.floor((tx + ex - ox) * inv_cell))
            iy0 = int(np.floor((ty - ey - oy) * inv_cell))
            iy1 = int(np.floor((ty + ey - oy) * inv_cell))
            iz0 = int(np.floor((tz - ez - oz) * inv_cell))
            iz1 = int(np.floor((tz + ez - oz) * inv_cell))
            if ix1 < 0 or iy1 < 0 or iz1 < 0 or ix0 >= gnx or iy0 >= gny or iz0 >= gnz:
                continue
            ix0 = max(ix0, 0)
            iy0 = max(iy0, 0)
            iz0 = max(iz0, 0)
            ix1 = min(ix1, gnx - 1)
            iy1 = min(iy1, gny - 1)
            iz1 = min(iz1, gnz - 1)
            cur += 1
            for ix in range(ix0, ix1 + 1):
                for iy in range(iy0, iy1 + 1):
                    base = (ix * gny + iy) * gnz
                    for u in range(cell_start[base + iz0], cell_start[base + iz1 + 1]):
                        o = cell_items[u]
                        if stamp[o] == cur:
                            continue
                        stamp[o] = cur
                        if (aabb_lo[o, 0] > tx + ex or aabb_hi[o, 0] < tx - ex or aabb_lo[o, 1] > ty + ey
                                or aabb_hi[o, 1] < ty - ey or aabb_lo[o, 2] > tz + ez or aabb_hi[o, 2] < tz - ez):
                            continue
                        if skip >= 0 and olabel[o] == fruit_label and oinst[o] == skip:
                            continue
                        # axis segment in the box frame
                        wx = seg_a[o, 0] - tx
                        wy = seg_a[o, 1] - ty
                        wz = seg_a[o, 2] - tz
                        ax = pose[0, 0] * wx + pose[1, 0] * wy + pose[2, 0] * wz
                        ay = pose[0, 1] * wx + pose[1, 1] * wy + pose[2, 1] * wz
                        az = pose[0, 2] * wx + pose[1, 2] * wy + pose[2, 2] * wz
                        wx = seg_b[o, 0] - seg_a[o, 0]
                        wy = seg_b[o, 1] - seg_a[o, 1]
                        wz = seg_b[o, 2] - seg_a[o, 2]
                        dx = pose[0, 0] * wx + pose[1, 0] * wy + pose[2, 0] * wz
                        dy = pose[0, 1] * wx + pose[1, 1] * wy + pose[2, 1] * wz
                        dz = pose[0, 2] * wx + pose[1, 2] * wy + pose[2, 2] * wz
                        # The capped cylinder lies within its radius of the axis segment and every leaf sphere
                        # within the safety zone of the box: a segment missing the box grown by both (a
                        # superset of the rounded box) cannot bring them into contact.
                        g = orad[o] + zone
                        if not _segment_meets_box(ax, ay, az, dx, dy, dz, hx + g, hy + g, hz + g):
                            continue
                        # The axis segment (inside the cylinder) entering the box itself is a box contact
                        # (FCL's) and so a sphere contact too: no descent needed. Otherwise descend.
                        if (_segment_meets_box(ax, ay, az, dx, dy, dz, hx, hy, hz)
                                or _box_hits_cylinder(pose, box_root[b], nc, nr, nf, nn, oc, oa, oh, orad, o,
                                                      stack, p)):
                            kind[m] = 1
                            hit_a[m] = b
                            hit_b[m] = o
                            found = True
                            break
                    if found:
                        break
                if found:
                    break
            if found:
                break


def check_many(fast_arm: FastArm, scene: FastScene, qs: np.ndarray, world_T_bases: np.ndarray,
               skip_fruit: np.ndarray | None = None, self_collision: bool = True, self_budget: int = 4096
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """First contact of each configuration: (kind (M,) int8 HitKind, box (M,), obstacle row or other box (M,)).

    ``qs`` (M, n); ``world_T_bases`` (M, 4, 4) mounts; ``skip_fruit`` (M,) fruit instance to ignore (−1: none).
    ``self_budget``: sphere-pair tests allowed per link pair whose boxes are closer than the safety zone
    but do not overlap; past it the pair counts as colliding (conservative, bounds the time per check).
    """
    qs = np.ascontiguousarray(np.atleast_2d(qs), dtype=float)
    m = len(qs)
    ch = fast_arm.chain
    if qs.shape[1] != ch.nq:
        raise ValueError(f"check_many: configurations need {ch.nq} joints, got {qs.shape[1]}")
    mounts = np.ascontiguousarray(np.broadcast_to(np.asarray(world_T_bases, float), (m, 4, 4)))
    skip = (np.full(m, -1, np.int64) if skip_fruit is None
            else np.ascontiguousarray(np.broadcast_to(np.asarray(skip_fruit, np.int64), (m,))))
    kind = np.empty(m, np.int8)
    a = np.empty(m, np.int64)
    b = np.empty(m, np.int64)
    c = scene.cylinders
    _check_kernel(qs, mounts, skip, int(Label.FRUIT), bool(self_collision),
                  ch.parent, ch.placement, ch.axis, ch.prismatic, ch.box_joint, ch.joint_T_box, fast_arm.box_root,
                  fast_arm.box_half, fast_arm.box_bound, fast_arm.safety_zone + _EPS, self_budget,
                  fast_arm.node_centre, fast_arm.node_radius, fast_arm.node_first, fast_arm.node_count,
                  fast_arm.node_half, fast_arm.pair_i, fast_arm.pair_j,
                  scene.seg_a, scene.seg_b, scene.aabb_lo, scene.aabb_hi, scene.grid_origin, scene.grid_dims,
                  scene.grid_cell, scene.cell_start, scene.cell_items,
                  c.centre, c.axis, c.half_length, c.radius, c.label, c.instance, kind, a, b)
    return kind, a, b


class FastChecker(CollisionChecker):
    """Sphere-octree checker at one rail position, conservative against :class:`FclChecker`.

    ``check`` reports the first contact found (not every contact, unlike FCL's). Not thread-safe only in
    the sense that it keeps a counter; the kernels themselves share nothing.
    """

    def __init__(self, arm: ArmModel, scene: CollisionScene, rail_position: float,
                 config: FastCheckerConfig | None = None, *, fast_arm: FastArm | None = None,
                 fast_scene: FastScene | None = None):
        self.config = config if config is not None else FastCheckerConfig()
        self.arm = arm
        self.scene = scene
        self.rail_position = float(rail_position)
        self.world_T_base = world_T_base(self.rail_position)
        self.fast_arm = fast_arm if fast_arm is not None else FastArm.build(arm, self.config.octree)
        self.fast_scene = fast_scene if fast_scene is not None else FastScene.from_scene(scene, self.config.group_size)
        self.n_checks = 0

    def _run(self, qs: np.ndarray):
        qs = np.atleast_2d(np.asarray(qs, float))
        self.n_checks += len(qs)
        return check_many(self.fast_arm, self.fast_scene, qs, self.world_T_base, None, self.config.self_collision,
                          self.config.self_budget)

    def is_free(self, q: np.ndarray) -> bool:
        return bool(self._run(q)[0][0] == HitKind.FREE)

    def check_batch(self, qs: np.ndarray) -> np.ndarray:
        return self._run(qs)[0] == HitKind.FREE

    def check(self, q: np.ndarray) -> CollisionReport:
        q = np.array(q, dtype=float)
        kind, a, b = (x[0] for x in self._run(q))
        boxes = self.arm.link_boxes
        env: tuple[EnvironmentContact, ...] = ()
        selfc: tuple[SelfContact, ...] = ()
        if kind == HitKind.ENVIRONMENT:
            c = self.fast_scene.cylinders
            env = (EnvironmentContact(boxes[a].name, ObstacleId(Label(int(c.label[b])), int(c.instance[b]),
                                                                int(c.segment[b]))),)
        elif kind == HitKind.SELF:
            selfc = (SelfContact(boxes[a].name, boxes[b].name),)
        q.flags.writeable = False
        return CollisionReport(q, env, selfc)
