"""The robots the stack knows: the CROPS 9-DOF arm (Bac 2015), the cucumber PPRR arm (Van Henten 2009), and
any URDF arm, all as :class:`~harvest.planning.arm_model.ArmModel` over a pinocchio model.

Van Henten et al. 2009 §4.1: a four-link PPRR manipulator, "the cart that moves between the rows is used as
a first prismatic link on top of which a vertical prismatic link and two rotational links in the horizontal
plane are mounted"; §3.3.3 (Case 3): the optimised PRR part has links of 499 mm and 223 mm; §3.2.2: link
widths 110 / 90 / 70 mm; §3.1: prismatic travel 50–600 mm and rotations ±360°.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from harvest.planning.arm_model import ArmModel, LinkBox
from harvest.planning.crops_arm import build_crops_arm

__all__ = ["PprrConfig", "build_pprr_arm", "UrdfArmConfig", "load_urdf_arm", "example_urdf_path", "build_robot",
           "ROBOT_NAMES", "UnknownRobot"]

log = logging.getLogger(__name__)

ROBOT_NAMES: tuple[str, ...] = ("crops", "pprr", "ur5")


class UnknownRobot(ValueError):
    """A robot name that is neither built in nor a readable URDF file."""


@dataclass(frozen=True, slots=True)
class PprrConfig:
    """Van Henten 2009 PPRR cucumber arm. Base frame: x along the row (cart), z up.

    ``cart_range_m`` is an ASSUMPTION (the paper's cart is the platform; ±1 m of travel around the base);
    ``lift_range_m`` = the paper's prismatic limits 50–600 mm (§3.1); rotations ±360° (§3.1).
    """

    link2_length_m: float = 0.499     # §3.3.3
    link3_length_m: float = 0.223     # §3.3.3
    cart_range_m: tuple[float, float] = (-1.0, 1.0)
    lift_range_m: tuple[float, float] = (0.05, 0.60)
    rotation_limit_rad: float = 2 * np.pi
    widths_m: tuple[float, float, float] = (0.110, 0.090, 0.070)   # §3.2.2: lift column, link 2, link 3
    velocity: float = 1.0


def _box(name: str, link: int, joint_id: int, size, centre) -> LinkBox:
    t = np.eye(4)
    t[:3, 3] = centre
    b = LinkBox(name, link, joint_id, np.asarray(size, float), t)
    b.size.flags.writeable = False
    b.joint_T_box.flags.writeable = False
    return b


def build_pprr_arm(config: PprrConfig | None = None) -> ArmModel:
    cfg = config if config is not None else PprrConfig()
    model = pin.Model()
    model.name = "pprr_cucumber"
    j1 = model.addJoint(0, pin.JointModelPX(), pin.SE3.Identity(), "cart")
    j2 = model.addJoint(j1, pin.JointModelPZ(), pin.SE3.Identity(), "lift")
    j3 = model.addJoint(j2, pin.JointModelRZ(), pin.SE3.Identity(), "shoulder")
    j4 = model.addJoint(j3, pin.JointModelRZ(), pin.SE3(np.eye(3), np.array([cfg.link2_length_m, 0, 0])), "elbow")
    for j in (j1, j2, j3, j4):
        model.appendBodyToJoint(j, pin.Inertia.FromBox(1.0, 0.1, 0.1, 0.1), pin.SE3.Identity())
    tcp = model.addFrame(pin.Frame("tcp", j4, 0, pin.SE3(np.eye(3), np.array([cfg.link3_length_m, 0, 0])),
                                   pin.FrameType.OP_FRAME))
    r = cfg.rotation_limit_rad
    lower = np.array([cfg.cart_range_m[0], cfg.lift_range_m[0], -r, -r])
    upper = np.array([cfg.cart_range_m[1], cfg.lift_range_m[1], r, r])
    model.lowerPositionLimit, model.upperPositionLimit = lower.copy(), upper.copy()
    w0, w2, w3 = cfg.widths_m
    boxes = (_box("link2", 3, j3, (cfg.link2_length_m + w2, w2, w2), (cfg.link2_length_m / 2, 0, 0)),
             _box("link3", 4, j4, (cfg.link3_length_m + w3, w3, w3), (cfg.link3_length_m / 2, 0, 0)))
    vel = np.full(4, cfg.velocity)
    for a in (lower, upper, vel):
        a.flags.writeable = False
    prismatic = np.array([True, True, False, False])
    return ArmModel(cfg, model, ("cart", "lift", "shoulder", "elbow"), lower, upper, vel, vel.copy(), prismatic,
                    boxes, (), tcp, tcp, "pprr")


@dataclass(frozen=True, slots=True)
class UrdfArmConfig:
    """``tcp_frame``: the URDF frame used as the tool (default: the last frame of the model)."""

    path: str
    tcp_frame: str = ""


def example_urdf_path(name: str = "ur5") -> Path:
    """A URDF shipped by the ``example-robot-data`` wheel (ur5: ur_description/urdf/ur5_robot.urdf)."""
    import sysconfig

    files = {"ur5": "ur_description/urdf/ur5_robot.urdf", "panda": "panda_description/urdf/panda.urdf"}
    if name not in files:
        raise UnknownRobot(f"no example URDF named {name!r}; known: {', '.join(files)}")
    for root in {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}:
        p = Path(root) / "cmeel.prefix/share/example-robot-data/robots" / files[name]
        if p.exists():
            return p
    raise UnknownRobot(f"example URDF {name!r} not found: is the example-robot-data package installed?")


def load_urdf_arm(config: UrdfArmConfig) -> ArmModel:
    """Any fixed-base URDF arm of 1-DOF joints. No link boxes (collision geometry is not imported)."""
    path = Path(config.path)
    if not path.is_file():
        raise UnknownRobot(f"URDF file not found: {path}")
    model = pin.buildModelFromUrdf(str(path))
    tcp = model.getFrameId(config.tcp_frame) if config.tcp_frame else len(model.frames) - 1
    if tcp >= len(model.frames):
        raise UnknownRobot(f"{path}: no frame named {config.tcp_frame!r}")
    lower = np.array(model.lowerPositionLimit, float)
    upper = np.array(model.upperPositionLimit, float)
    vel = np.array(model.velocityLimit, float)
    prismatic = np.array([model.joints[j].shortname().startswith("JointModelP") for j in range(1, model.njoints)])
    for a in (lower, upper, vel):
        a.flags.writeable = False
    return ArmModel(config, model, tuple(model.names[1:]), lower, upper, vel, vel.copy(), prismatic, (), (),
                    tcp, tcp, model.name or path.stem)


def build_robot(name: str) -> ArmModel:
    """'crops', 'pprr', 'ur5' (example-robot-data), or a path to a .urdf file."""
    if name == "crops":
        return build_crops_arm()
    if name == "pprr":
        return build_pprr_arm()
    if name == "ur5":
        return load_urdf_arm(UrdfArmConfig(str(example_urdf_path("ur5")), "tool0"))
    if name.endswith(".urdf"):
        return load_urdf_arm(UrdfArmConfig(name))
    raise UnknownRobot(f"unknown robot {name!r}: use one of {', '.join(ROBOT_NAMES)} or a .urdf path")
