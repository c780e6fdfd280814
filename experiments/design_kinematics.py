"""Planar serial chains of any R/P string in the horizontal slice (Van Henten et al. 2009 §2.1, §3.1.2).

Each link i is, in the paper's DH terms with the offset a = 0 (§3.1.2 "the link offset a was fixed at a
value of zero"): an R link turns by its joint angle θ_i (deg, the control variable) and then runs its
optimised length d_i (mm); a P link (telescopic) turns by its optimised twist α_i (deg) and then runs its
extension d_i (mm, the control variable). The twist of a P link is read as the in-plane angle between its
axis and the previous link (the only reading under which a twist changes anything in a planar chain).
Joint values are in degrees (R) and millimetres (P), the units of Eq. 2. Every function is vectorised over
configurations ``q`` of shape (N, n).

Each link is drawn and collision-checked as a capsule: its segment with half its width all round (a
rectangle of that width with rounded ends). Self-collision is not checked: in the top view links overlap
at different heights, as in the paper's planar abstraction.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from harvest.experiments.design_scene import START_HEADING_DEG

#: Van Henten 2009 §3.1.2: rotations ±360°, prismatic travel 50–600 mm.
ROTATION_LIMIT_DEG = 360.0
PRISMATIC_LIMITS_MM = (50.0, 600.0)


class KinematicsError(ValueError):
    """A chain that cannot be built: unknown joint type, wrong number of parameters or widths."""


@dataclass(frozen=True)
class Chain:
    """A planar R/P chain. ``params[i]``: d_i (mm) of an R link, twist α_i (deg) of a P link.

    ``lower``/``upper``: joint limits (deg for R, mm for P); ``widths``: link widths (mm); ``base``: (x, y)
    of the first joint (mm); ``start``: the start configuration, or ``None`` for the stretched one of
    :func:`start_configuration`.
    """

    types: str
    params: tuple[float, ...]
    widths: tuple[float, ...]
    base: tuple[float, float] = (0.0, 0.0)
    lower: tuple[float, ...] | None = None
    upper: tuple[float, ...] | None = None
    start: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        n = len(self.types)
        if n == 0 or set(self.types) - {"R", "P"}:
            raise KinematicsError(f"link types must be a string of R and P, got {self.types!r}")
        for name in ("params", "widths"):
            if len(getattr(self, name)) != n:
                raise KinematicsError(f"{self.types}: {name} needs {n} values, got {len(getattr(self, name))}")
        if self.lower is None:
            object.__setattr__(self, "lower", tuple(-ROTATION_LIMIT_DEG if t == "R" else PRISMATIC_LIMITS_MM[0]
                                                    for t in self.types))
        if self.upper is None:
            object.__setattr__(self, "upper", tuple(ROTATION_LIMIT_DEG if t == "R" else PRISMATIC_LIMITS_MM[1]
                                                    for t in self.types))

    @property
    def n(self) -> int:
        return len(self.types)

    @property
    def revolute(self) -> np.ndarray:
        return np.array([t == "R" for t in self.types])


def fk(chain: Chain, q) -> tuple[np.ndarray, np.ndarray]:
    """Joint positions (N, n+1, 2) mm (base first, TCP last) and link headings (N, n) deg."""
    q = np.atleast_2d(np.asarray(q, float))
    n_cfg = q.shape[0]
    pts = np.empty((n_cfg, chain.n + 1, 2))
    pts[:, 0] = chain.base
    heads = np.empty((n_cfg, chain.n))
    h = np.full(n_cfg, START_HEADING_DEG)
    for i, t in enumerate(chain.types):
        if t == "R":
            h = h + q[:, i]
            length = chain.params[i]
        else:
            h = h + chain.params[i]
            length = q[:, i]
        r = np.radians(h)
        pts[:, i + 1, 0] = pts[:, i, 0] + length * np.cos(r)
        pts[:, i + 1, 1] = pts[:, i, 1] + length * np.sin(r)
        heads[:, i] = h
    return pts, heads


def tcp_pose(chain: Chain, q) -> np.ndarray:
    """(N, 3): TCP x, y (mm) and heading (deg, unwrapped) — the picking angle."""
    pts, heads = fk(chain, q)
    return np.column_stack([pts[:, -1, 0], pts[:, -1, 1], heads[:, -1]])


def jacobian(chain: Chain, q, per_degree: bool = False) -> np.ndarray:
    """(N, 3, n): d(x, y, heading)/dq. R columns per radian (mm/rad, rad/rad), or per degree with
    ``per_degree`` (mm/deg, deg/deg); P columns per mm (mm/mm, 0)."""
    q = np.atleast_2d(np.asarray(q, float))
    pts, heads = fk(chain, q)
    tcp = pts[:, -1]
    jac = np.zeros((q.shape[0], 3, chain.n))
    unit = np.pi / 180 if per_degree else 1.0
    for i, t in enumerate(chain.types):
        if t == "R":
            rel = tcp - pts[:, i]
            jac[:, 0, i] = -rel[:, 1] * unit
            jac[:, 1, i] = rel[:, 0] * unit
            jac[:, 2, i] = 1.0
        else:
            r = np.radians(heads[:, i])
            jac[:, 0, i] = np.cos(r)
            jac[:, 1, i] = np.sin(r)
    return jac


def start_configuration(chain: Chain) -> np.ndarray:
    """The start "stretched ... in the path parallel to the plants" (§3.1.1), ASSUMED as: every R joint
    turns the link it carries parallel to the path (heading 0), every P joint is retracted to its lower
    limit (so the robot's initial position is its base, as §3.2.3 reads Table 4's base values); a P link's
    twist keeps its link off the path direction (nothing can turn it back)."""
    if chain.start is not None:
        return np.asarray(chain.start, float)
    q = np.zeros(chain.n)
    h = START_HEADING_DEG
    for i, t in enumerate(chain.types):
        if t == "R":
            q[i] = START_HEADING_DEG - h
            h = START_HEADING_DEG
        else:
            q[i] = chain.lower[i]
            h += chain.params[i]
    return q


def _wrap(deg):
    return (np.asarray(deg) + 180.0) % 360.0 - 180.0


def ik(chain: Chain, goal_xy, heading_deg: float, seeds_per_joint: int = 10, iterations: int = 40,
       tol_mm: float = 1e-6) -> np.ndarray:
    """All joint solutions (k, n) within the limits putting the TCP at ``goal_xy`` with heading
    ``heading_deg`` (the picking angle): Newton from a grid of seeds, deduplicated, and every R angle in
    each of its 360° equivalents inside the limits (they are different goals for the path search).
    Only for non-redundant chains (n = 3: two position and one heading constraint)."""
    if chain.n != 3:
        raise KinematicsError(f"ik needs a non-redundant chain of 3 joints, {chain.types} has {chain.n}")
    rev = chain.revolute
    lo = np.where(rev, -180.0, chain.lower)
    hi = np.where(rev, 180.0, chain.upper)
    axes = [np.linspace(a, b, seeds_per_joint, endpoint=not r) for a, b, r in zip(lo, hi, rev)]
    q = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, chain.n)
    goal = np.array([goal_xy[0], goal_xy[1]], float)
    step_cap = np.where(rev, 30.0, 100.0)
    for _ in range(iterations):
        pose = tcp_pose(chain, q)
        res = np.column_stack([pose[:, :2] - goal, _wrap(pose[:, 2] - heading_deg)])
        jac = jacobian(chain, q, per_degree=True)
        jt = np.transpose(jac, (0, 2, 1))
        dq = -np.linalg.solve(jt @ jac + 1e-9 * np.eye(chain.n), (jt @ res[:, :, None]))[:, :, 0]
        dq = np.clip(dq, -step_cap, step_cap)
        q = q + dq
        q[:, rev] = _wrap(q[:, rev])
    pose = tcp_pose(chain, q)
    ok = (np.hypot(*(pose[:, :2] - goal).T) < tol_mm) & (np.abs(_wrap(pose[:, 2] - heading_deg)) < 1e-6)
    ok &= np.all(rev | ((q >= np.asarray(chain.lower) - 1e-9) & (q <= np.asarray(chain.upper) + 1e-9)), axis=1)
    if not ok.any():
        return np.zeros((0, chain.n))
    sols = np.unique(np.round(q[ok], 6), axis=0)
    keep = [sols[0]]
    for s in sols[1:]:
        if np.abs(s - keep[-1]).max() > 1e-4:
            keep.append(s)
    out = []
    for s in keep:
        options = [[v + k * 360.0 for k in (-1, 0, 1) if chain.lower[i] <= v + k * 360.0 <= chain.upper[i]]
                   if rev[i] else [min(max(v, chain.lower[i]), chain.upper[i])] for i, v in enumerate(s)]
        out.extend(itertools.product(*options))
    return np.array(out, float).reshape(-1, chain.n)


def segments_hit_boxes(p0: np.ndarray, p1: np.ndarray, radius: float, boxes: np.ndarray) -> np.ndarray:
    """(N,) bool: the capsule of segment p0→p1 (N, 2) and ``radius`` overlaps any box (k, 4)."""
    hit = np.zeros(len(p0), bool)
    if len(boxes) == 0 or len(p0) == 0:
        return hit
    lo = np.minimum(p0, p1).min(axis=0) - radius
    hi = np.maximum(p0, p1).max(axis=0) + radius
    d = p1 - p0
    dd = np.maximum((d * d).sum(axis=1), 1e-12)
    for x0, y0, x1, y1 in boxes:
        if x1 < lo[0] or x0 > hi[0] or y1 < lo[1] or y0 > hi[1]:
            continue
        hit |= _segment_in_box(p0, d, (x0 - radius, y0, x1 + radius, y1))
        hit |= _segment_in_box(p0, d, (x0, y0 - radius, x1, y1 + radius))
        for cx, cy in ((x0, y0), (x0, y1), (x1, y0), (x1, y1)):
            t = np.clip(((cx - p0[:, 0]) * d[:, 0] + (cy - p0[:, 1]) * d[:, 1]) / dd, 0.0, 1.0)
            ex = p0[:, 0] + t * d[:, 0] - cx
            ey = p0[:, 1] + t * d[:, 1] - cy
            hit |= ex * ex + ey * ey < radius * radius
    return hit


def _segment_in_box(p0, d, box) -> np.ndarray:
    """Liang–Barsky: the segment p0 + t d, t in [0, 1], meets the closed box."""
    t0 = np.zeros(len(p0))
    t1 = np.ones(len(p0))
    for axis, (lo, hi) in enumerate(((box[0], box[2]), (box[1], box[3]))):
        p, v = p0[:, axis], d[:, axis]
        par = v == 0
        with np.errstate(divide="ignore", invalid="ignore"):
            ta = (lo - p) / v
            tb = (hi - p) / v
        inside = (p >= lo) & (p <= hi)
        tmin = np.where(par, np.where(inside, -np.inf, np.inf), np.minimum(ta, tb))
        tmax = np.where(par, np.where(inside, np.inf, -np.inf), np.maximum(ta, tb))
        t0 = np.maximum(t0, tmin)
        t1 = np.minimum(t1, tmax)
    return t0 <= t1


def link_collides(chain: Chain, q, boxes: np.ndarray, link: int) -> np.ndarray:
    """(N,) bool: link ``link`` (0-based) of the configurations ``q`` hits a box."""
    pts, _ = fk(chain, q)
    return segments_hit_boxes(pts[:, link], pts[:, link + 1], chain.widths[link] / 2, boxes)


def collides(chain: Chain, q, boxes: np.ndarray) -> np.ndarray:
    """(N,) bool: any link of the configurations ``q`` hits a box."""
    pts, _ = fk(chain, q)
    hit = np.zeros(len(pts), bool)
    for k in range(chain.n):
        hit |= segments_hit_boxes(pts[:, k], pts[:, k + 1], chain.widths[k] / 2, boxes)
    return hit
