"""The numba kernels of the fast checker: sphere-octree descents against cylinders and between link boxes.

Plain arrays in, plain arrays out (no Python objects), compiled once and cached on disk
(:mod:`harvest.planning.warmup`). :mod:`harvest.planning.fast_collision` packs the arm and the scene
into these arrays; the reasoning behind each test (and why it stays conservative against FCL) is there.
"""
from __future__ import annotations

import numba
import numpy as np

from harvest.planning.chain import _mul, joint_poses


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


@numba.njit(cache=True, nogil=True)   # other threads (a servo loop) run meanwhile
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
