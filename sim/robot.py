"""The simulated robot: the CROPS arm and the rail platform as servo drivers behind trajectory controllers."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.control.joint_trajectory_controller import ControllerConfig, JointLimits, JointTrajectoryController
from harvest.planning.arm_model import ArmModel
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import home_configuration
from harvest.planning.rail import RAIL_JOINTS, RailConfig
from harvest.sim.joint_driver import JointFault, SimDriverConfig, SimulatedJointDriver


@dataclass(frozen=True, slots=True)
class SimRobotConfig:
    driver: SimDriverConfig = field(default_factory=SimDriverConfig)
    rail: RailConfig = field(default_factory=RailConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    arm_faults: tuple[JointFault, ...] = ()


def rail_limits(rail: RailConfig) -> JointLimits:
    return JointLimits(np.array([rail.lower_m]), np.array([rail.upper_m]), np.array([rail.velocity_m_s]),
                       np.array([rail.acceleration_m_s2]))


def arm_limits(arm: ArmModel) -> JointLimits:
    return JointLimits(np.asarray(arm.lower), np.asarray(arm.upper), np.asarray(arm.velocity_limit),
                       np.asarray(arm.acceleration_limit))


@dataclass
class SimRobot:
    """Arm and rail controllers over simulated drivers; the arm starts at home, the rail at ``initial_m``."""

    arm_controller: JointTrajectoryController
    rail_controller: JointTrajectoryController

    @classmethod
    def create(cls, config: SimRobotConfig = SimRobotConfig(), arm: ArmModel | None = None) -> "SimRobot":
        arm = arm if arm is not None else build_crops_arm()
        al = arm_limits(arm)
        arm_driver = SimulatedJointDriver(arm.joint_names, al.lower, al.upper, al.velocity,
                                          home_configuration(arm), config.driver, config.arm_faults)
        rl = rail_limits(config.rail)
        rail_driver = SimulatedJointDriver(RAIL_JOINTS, rl.lower, rl.upper, rl.velocity,
                                           np.array([config.rail.initial_m]), config.driver)
        return cls(JointTrajectoryController("arm", arm_driver, al, config.controller),
                   JointTrajectoryController("rail", rail_driver, rl, config.controller))
