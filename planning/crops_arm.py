"""The CROPS 9-DOF harvesting arm as a pinocchio model, built from the modified DH table of Bac 2015.

Bac et al. 2015 (§2.1, Table 1) give the arm in Craig's modified Denavit–Hartenberg convention::

    T_{i-1,i} = RotX(α_{i-1}) · TransX(a_{i-1}) · RotZ(θ_i) · TransZ(d_i)

Joint 1 is prismatic along z0 (a vertical lift), joints 2–9 are revolute. Our joint variables are offsets
from the table: d1 = 0.796 + q1, θ_i = θ_i(table) + q_i, so q = 0 reproduces the table. Because RotZ and
TransZ about/along the same axis commute, every joint placement (the constant part) is
RotX(α)·TransX(a)·RotZ(θ_table)·TransZ(d_table), followed by a pinocchio PZ / RZ joint.

Frames: ``base`` is DH frame 0, mounted on the rail platform by :func:`harvest.planning.platform.world_T_base`. ``tcp`` is the
tool centre point at the far face centre of the end-effector box (z9 = +0.26 m, same orientation as
frame 9); ``ee`` is the end-effector box centre (z9 = +0.13 m). At q = 0 the arm is stretched along
the rail, frame 9's y axis points down, so the end-effector's 110 mm height runs along y9 and its
170 mm width along x9.

Everything here that the paper does not state (joint limits, velocity / acceleration limits, link
cross-sections) is an assumption, documented on :class:`ArmConfig`. The model itself is the generic
:class:`~harvest.planning.arm_model.ArmModel`.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from harvest.planning.arm_model import ArmModel, LinkBox, box_around_segment, rot_x, rot_z, translation

__all__ = ["CROPS_DH", "JOINT_NAMES", "ArmConfig", "build_crops_arm", "dh_placement", "dh_fk"]

log = logging.getLogger(__name__)

_PI = np.pi

#: Bac 2015 Table 1: (a_{i-1} m, α_{i-1} rad, d_i m, θ_i rad, prismatic) for links 1..9.
CROPS_DH: tuple[tuple[float, float, float, float, bool], ...] = (
    (0.115, 0.0, 0.796, _PI / 2 + 0.2352, True),
    (0.480, 0.0, -0.200, -0.2352, False),
    (0.0, _PI / 2, 0.0, 0.0, False),
    (0.350, _PI, 0.0, 0.0, False),
    (0.350, _PI, 0.0, 0.0, False),
    (0.180, -_PI / 2, 0.0, -_PI / 2, False),
    (0.0, -_PI / 2, 0.150, 0.0, False),
    (0.0, _PI / 2, 0.0, 0.0, False),
    (0.0, -_PI / 2, 0.065, 0.0, False),
)

JOINT_NAMES: tuple[str, ...] = tuple(f"q{i}" for i in range(1, 10))

#: Link pairs (1-based link numbers, 9 = end effector) never checked for self-collision.
#: Bac 2015 §2.3.1: pairs 1–3, 5–9, 6–9 and 7–9 never collide. Ours in addition: 6–8, whose boxes
#: overlap structurally at every configuration (links 7 has zero length, so frames 7 and 8 share an
#: origin and link 6's box ends where link 8's begins). Adjacent links always touch at their joint.
BAC_EXCLUDED_PAIRS: tuple[tuple[int, int], ...] = ((1, 3), (5, 9), (6, 9), (7, 9))
STRUCTURAL_EXCLUDED_PAIRS: tuple[tuple[int, int], ...] = ((6, 8),)


def _deg(x: float) -> float:
    return float(np.deg2rad(x))


@dataclass(frozen=True, slots=True)
class ArmConfig:
    """Limits and collision geometry of the CROPS arm.

    The paper gives neither joint limits nor speeds; every default below is an ASSUMPTION chosen to be
    plausible for this arm (a 0.8 m lift stroke, wide revolute ranges short of a full turn so that the
    cabling of a real arm is respected). Units: m, rad, m/s, rad/s, m/s², rad/s².
    """

    #: ASSUMPTION: lift stroke q1 ∈ [−0.35, 0.45] m around the table's d1 = 0.796 m, so joint 1 sits
    #: at 0.446–1.246 m above the base (fruit at 0.5–1.3 m, Bac 2015 §2.2.2 "height range of about 1 m").
    lower: tuple[float, ...] = (-0.35, _deg(-170), _deg(-170), _deg(-160), _deg(-160),
                                _deg(-180), _deg(-150), _deg(-180), _deg(-180))
    upper: tuple[float, ...] = (0.45, _deg(170), _deg(170), _deg(160), _deg(160),
                                _deg(180), _deg(150), _deg(180), _deg(180))
    #: ASSUMPTION: joint speed limits, prismatic (m/s) and revolute (rad/s).
    prismatic_velocity: float = 0.4
    revolute_velocity: float = 1.0
    #: ASSUMPTION: joint acceleration limits, prismatic (m/s²) and revolute (rad/s²).
    prismatic_acceleration: float = 1.0
    revolute_acceleration: float = 2.0
    #: ASSUMPTION: square cross-section (m) of the link boxes of links 1..8; links 1–5 are the
    #: 0.08–0.10 m arm tubes, 6–8 the 0.07 m wrist. Each box also extends half its cross-section past
    #: both joint origins, to cover the joint housings.
    link_cross_sections: tuple[float, ...] = (0.10, 0.10, 0.09, 0.09, 0.08, 0.07, 0.07, 0.07)
    #: End-effector bounding box (Bac 2015 §2.1): 170 mm wide (x9), 260 mm long (z9), 110 mm high (y9).
    ee_width: float = 0.170
    ee_length: float = 0.260
    ee_height: float = 0.110

    def __post_init__(self):
        if len(self.lower) != 9 or len(self.upper) != 9:
            raise ValueError("ArmConfig.lower/upper: need 9 values each")
        if any(lo >= hi for lo, hi in zip(self.lower, self.upper)):
            raise ValueError("ArmConfig.lower: every lower limit must be below its upper limit")
        if len(self.link_cross_sections) != 8:
            raise ValueError("ArmConfig.link_cross_sections: need 8 values (links 1..8)")


def dh_placement(a: float, alpha: float, d: float, theta: float) -> np.ndarray:
    """Craig's modified DH transform T_{i-1,i} = RotX(α)·TransX(a)·RotZ(θ)·TransZ(d)."""
    return rot_x(alpha) @ translation(a, 0.0, 0.0) @ rot_z(theta) @ translation(0.0, 0.0, d)


def dh_fk(q: np.ndarray, dh: tuple[tuple[float, float, float, float, bool], ...] = CROPS_DH) -> np.ndarray:
    """Independent pure-numpy modified-DH forward kinematics: base_T_frame_i for i = 1..9, shape (9, 4, 4).

    Used to check the pinocchio model; not used on the planners' path.
    """
    q = np.asarray(q, dtype=float)
    if q.shape != (len(dh),):
        raise ValueError(f"dh_fk: q must have shape ({len(dh)},), got {q.shape}")
    out = np.empty((len(dh), 4, 4))
    acc = np.eye(4)
    for i, (a, alpha, d, theta, prismatic) in enumerate(dh):
        if prismatic:
            d = d + q[i]
        else:
            theta = theta + q[i]
        acc = acc @ dh_placement(a, alpha, d, theta)
        out[i] = acc
    return out


def build_crops_arm(config: ArmConfig | None = None) -> ArmModel:
    """Build the CROPS arm model from Bac 2015 Table 1 (see the module docstring for conventions)."""
    config = config if config is not None else ArmConfig()
    model = pin.Model()
    model.name = "crops_9dof"
    parent = 0
    parent_frame = 0  # the universe frame
    joint_ids: list[int] = []
    for i, (a, alpha, d, theta, prismatic) in enumerate(CROPS_DH):
        placement = pin.SE3(dh_placement(a, alpha, d, theta))
        joint_model = pin.JointModelPZ() if prismatic else pin.JointModelRZ()
        jid = model.addJoint(parent, joint_model, placement, JOINT_NAMES[i])
        # A small nominal inertia so that dynamics algorithms are usable (masses are not in the paper).
        model.appendBodyToJoint(jid, pin.Inertia.FromBox(1.0, 0.1, 0.1, 0.1), pin.SE3.Identity())
        joint_frame = model.addJointFrame(jid, parent_frame)
        parent_frame = model.addBodyFrame(f"link{i + 1}", jid, pin.SE3.Identity(), joint_frame)
        joint_ids.append(jid)
        parent = jid

    prismatic = np.array([row[4] for row in CROPS_DH])
    lower = np.array(config.lower, dtype=float)
    upper = np.array(config.upper, dtype=float)
    vel = np.where(prismatic, config.prismatic_velocity, config.revolute_velocity)
    acc = np.where(prismatic, config.prismatic_acceleration, config.revolute_acceleration)
    model.lowerPositionLimit = lower.copy()
    model.upperPositionLimit = upper.copy()
    model.velocityLimit = vel.copy()

    j9 = joint_ids[-1]
    flange_frame = model.getFrameId("link9")
    ee_T = translation(0.0, 0.0, 0.5 * config.ee_length)
    tcp_T = translation(0.0, 0.0, config.ee_length)
    ee_frame_id = model.addFrame(pin.Frame("ee", j9, flange_frame, pin.SE3(ee_T), pin.FrameType.OP_FRAME))
    tcp_frame_id = model.addFrame(pin.Frame("tcp", j9, flange_frame, pin.SE3(tcp_T), pin.FrameType.OP_FRAME))

    boxes: list[LinkBox] = []
    for i in range(8):
        # Next joint origin, in link i's frame: constant, since joint i+1 moves about its own origin.
        a, alpha, d, theta, _ = CROPS_DH[i + 1]
        p1 = dh_placement(a, alpha, d, theta)[:3, 3]
        size, t = box_around_segment(np.zeros(3), p1, config.link_cross_sections[i])
        boxes.append(LinkBox(f"link{i + 1}", i + 1, joint_ids[i], size, t))
    boxes.append(LinkBox("ee", 9, j9, np.array([config.ee_width, config.ee_height, config.ee_length]), ee_T))
    for b in boxes:
        b.size.flags.writeable = False
        b.joint_T_box.flags.writeable = False

    excluded = set(BAC_EXCLUDED_PAIRS) | set(STRUCTURAL_EXCLUDED_PAIRS)
    pairs = tuple((i, j) for i in range(len(boxes)) for j in range(i + 2, len(boxes))
                  if (boxes[i].link, boxes[j].link) not in excluded)

    for arr in (lower, upper, vel, acc, prismatic):
        arr.flags.writeable = False
    log.debug("built CROPS arm: %d joints, %d link boxes, %d self-collision pairs", model.nq, len(boxes), len(pairs))
    return ArmModel(config, model, JOINT_NAMES, lower, upper, vel, acc, prismatic, tuple(boxes), pairs,
                    tcp_frame_id, ee_frame_id)
