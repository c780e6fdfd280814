"""Home configuration and goal configurations (Bac 2015 §2.3.2)."""
import numpy as np
import pytest

from harvest.mapping.collision_scene import CollisionScene
from harvest.mapping.types import CylinderChain, ObstacleMap
from harvest.perception.types import Label
from harvest.planning.arm_model import fk, link_poses, make_workspace
from harvest.planning.collision import FclChecker
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import GoalConfig, find_goal, home_configuration
from harvest.planning.harvest_pose import harvest_pose
from harvest.planning.ik import IkConfig
from harvest.planning.kinematics import pose_error
from harvest.planning.platform import world_T_base
from harvest.planning.types import GoalStatus

from test_planning_scenes import make_row

RAIL = 0.0


@pytest.fixture(scope="module")
def arm():
    return build_crops_arm()


@pytest.mark.parametrize("rail", [-0.5, 0.0, 0.5])
def test_home_is_free_and_clear_of_the_row(arm, rail):
    q = home_configuration(arm)
    assert arm.within_limits(q)
    m = make_row(stem_xs=(-0.5, -0.25, 0.0, 0.25, 0.5), fruit_on=(0, 1, 2, 3, 4), stem_y=0.55)
    report = FclChecker(arm, CollisionScene(m), rail).check(q)
    assert report.free, report.reason
    ws = make_workspace(arm)
    assert (world_T_base(rail) @ fk(arm, ws, q))[1, 3] < 0.35
    assert np.all((world_T_base(rail) @ link_poses(arm, ws, q))[:, 1, 3] < 0.35)


def test_find_goal_found(arm, rng):
    m = make_row(stem_xs=(0.0, 0.2, 0.4), fruit_on=(0, 1, 2))
    fruit = m.fruit_by_instance(1)
    checker = FclChecker(arm, CollisionScene(m, exclude_fruit=1), RAIL)
    goal = find_goal(arm, checker, fruit, RAIL, rng)
    assert goal.status is GoalStatus.FOUND, goal.reason
    assert goal.q.shape == (9,) and goal.fruit_instance == 1 and goal.phi_ee == 0.0
    assert checker.is_free(goal.q)
    dp, dr = pose_error(world_T_base(RAIL) @ fk(arm, make_workspace(arm), goal.q), harvest_pose(fruit, 0.0))
    assert dp < IkConfig().position_tolerance and dr < IkConfig().rotation_tolerance


def test_find_goal_out_of_reach(arm, rng):
    m = make_row(stem_y=2.6)
    checker = FclChecker(arm, CollisionScene(m, exclude_fruit=1), RAIL)
    goal = find_goal(arm, checker, m.fruit[0], RAIL, rng, GoalConfig(n_seeds=4))
    assert goal.status is GoalStatus.OUT_OF_REACH
    assert goal.q.shape == (0,)
    assert "no IK solution" in goal.reason and "fruit 1" in goal.reason


def test_find_goal_all_collide_names_the_obstacle(arm, rng):
    m = make_row(stem_xs=(0.0, 0.2, 0.4), fruit_on=(1,))
    fruit = m.fruit[0]
    tcp = harvest_pose(fruit, 0.0)[:3, 3]
    # A support wire running along the row right through the pre-grasp pose blocks every solution.
    wire = CylinderChain(Label.WIRE, 42, np.array([[-1.0, tcp[1] - 0.05, tcp[2]], [1.5, tcp[1] - 0.05, tcp[2]]]), 0.003)
    blocked = ObstacleMap(m.header, b"", m.resolution, m.stems, (*m.wires, wire), m.fruit)
    checker = FclChecker(arm, CollisionScene(blocked, exclude_fruit=fruit.instance), RAIL)
    goal = find_goal(arm, checker, fruit, RAIL, rng)
    assert goal.status is GoalStatus.ALL_COLLIDE
    assert "WIRE 42" in goal.reason


def test_phi_dev_is_the_wrapped_angular_distance(arm, rng):
    """A fruit at φ_Fruit = 350° harvested at φ_EE = 0 deviates by 10°, not 350° (Bac 2015 Eq. 1)."""
    import dataclasses

    m = make_row(stem_y=2.6)        # out of reach: φ_Dev is reported whatever the outcome
    fruit = dataclasses.replace(m.fruit[0], azimuth=float(np.radians(350.0)))
    checker = FclChecker(arm, CollisionScene(m, exclude_fruit=fruit.instance), RAIL)
    goal = find_goal(arm, checker, fruit, RAIL, rng, GoalConfig(n_seeds=1))
    assert goal.phi_dev == pytest.approx(np.radians(10.0))
