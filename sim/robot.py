"""The simulated robot: the CROPS arm and the platform (rail, or rail and lift) as servo drivers behind
trajectory controllers that share one platform interlock; each controller keeps its own commander lease."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from harvest.control.clock import Clock, WallClock
from harvest.control.interlock import InterlockConfig, PlatformInterlock
from harvest.control.joint_trajectory_controller import ControllerConfig, JointLimits, JointTrajectoryController
from harvest.control.lease import CommanderLease, LeaseConfig
from harvest.planning.arm_model import ArmModel
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import home_configuration
from harvest.planning.platform import PlatformConfig
from harvest.sim.joint_driver import JointFault, SimDriverConfig, SimulatedJointDriver

__all__ = ["SimRobotConfig", "SimRobot", "arm_limits", "platform_limits"]


@dataclass(frozen=True, slots=True)
class SimRobotConfig:
    driver: SimDriverConfig = field(default_factory=SimDriverConfig)
    platform: PlatformConfig = field(default_factory=PlatformConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    lease: LeaseConfig = field(default_factory=LeaseConfig)
    interlock: InterlockConfig = field(default_factory=InterlockConfig)
    arm_faults: tuple[JointFault, ...] = ()


def platform_limits(platform: PlatformConfig) -> JointLimits:
    return JointLimits(platform.array("lower_m"), platform.array("upper_m"), platform.array("velocity_m_s"),
                       platform.array("acceleration_m_s2"))


def arm_limits(arm: ArmModel) -> JointLimits:
    return JointLimits(np.asarray(arm.lower), np.asarray(arm.upper), np.asarray(arm.velocity_limit),
                       np.asarray(arm.acceleration_limit))


@dataclass
class SimRobot:
    """Arm and platform controllers over simulated drivers; the arm starts at home, the platform at its
    axes' ``initial_m``. ``start()`` runs both servo loops on ``clock`` (the wall clock by default)."""

    arm_controller: JointTrajectoryController
    rail_controller: JointTrajectoryController
    arm_driver: SimulatedJointDriver
    rail_driver: SimulatedJointDriver

    @classmethod
    def create(cls, config: SimRobotConfig = SimRobotConfig(), arm: ArmModel | None = None,
               clock: Clock | None = None) -> "SimRobot":
        arm = arm if arm is not None else build_crops_arm()
        clock = clock if clock is not None else WallClock()
        home = home_configuration(arm)
        al, pl = arm_limits(arm), platform_limits(config.platform)
        arm_driver = SimulatedJointDriver(arm.joint_names, al.lower, al.upper, al.velocity, al.acceleration, home,
                                          config.driver, config.arm_faults)
        rail_driver = SimulatedJointDriver(config.platform.joint_names, pl.lower, pl.upper, pl.velocity,
                                           pl.acceleration, config.platform.array("initial_m"), config.driver)
        interlock = PlatformInterlock(home, config.interlock)
        arm_ctl = JointTrajectoryController("arm", arm_driver, al, config.controller, clock=clock,
                                            lease=CommanderLease(config.lease), interlock=interlock)
        rail_ctl = JointTrajectoryController("rail", rail_driver, pl, config.controller, clock=clock,
                                             lease=CommanderLease(config.lease), interlock=interlock)
        interlock.attach(arm_ctl, rail_ctl)
        return cls(arm_ctl, rail_ctl, arm_driver, rail_driver)

    @property
    def controllers(self) -> tuple[JointTrajectoryController, JointTrajectoryController]:
        return self.arm_controller, self.rail_controller

    def start(self) -> "SimRobot":
        for c in self.controllers:
            c.start()
        return self

    def close(self) -> None:
        for c in self.controllers:
            c.close()
