"""Harvest poses, Jacobian and damped-least-squares IK."""
import numpy as np
import pytest

from harvest.planning.arm_model import fk, link_poses, make_workspace
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.rail import world_T_base
from harvest.planning.kinematics import IkConfig, approach_axis, harvest_pose, harvest_poses, jacobian, pose_error, solve_ik
from test_planning_scenes import make_row

RAIL = 0.0


@pytest.fixture(scope="module")
def arm():
    return build_crops_arm()


def test_harvest_pose_geometry():
    fruit = make_row().fruit[0]
    t = harvest_pose(fruit, 0.0, standoff=0.02)
    np.testing.assert_allclose(t[:3, 2], [0.0, 1.0, 0.0], atol=1e-12)          # approach into the row
    np.testing.assert_allclose(t[:3, 1], [0.0, 0.0, -1.0], atol=1e-12)         # box height vertical
    np.testing.assert_allclose(t[:3, 3], fruit.centre - [0.0, fruit.radius + 0.02, 0.0], atol=1e-12)
    assert np.linalg.det(t[:3, :3]) == pytest.approx(1.0)
    t30 = harvest_pose(fruit, np.deg2rad(30.0))
    np.testing.assert_allclose(t30[:3, 2], approach_axis(np.deg2rad(30.0)), atol=1e-12)
    assert t30[2, 2] == 0.0


def test_harvest_poses_batch_is_the_right_handed_frame_of_each_azimuth():
    fruit = make_row().fruit[0]
    phis = np.deg2rad(np.arange(0.0, 360.0, 10.0))
    ts = harvest_poses(fruit, phis, standoff=0.01)
    for phi, t in zip(phis, ts):
        a, y = approach_axis(phi), np.array([0.0, 0.0, -1.0])
        np.testing.assert_allclose(t[:3, :3], np.column_stack((np.cross(y, a), y, a)), atol=1e-12)
        np.testing.assert_allclose(t[:3, 3], fruit.centre - a * (fruit.radius + 0.01), atol=1e-12)
        np.testing.assert_allclose(t[3], [0.0, 0.0, 0.0, 1.0])


def test_jacobian_matches_finite_differences(arm, rng):
    ws = make_workspace(arm)
    q = rng.uniform(arm.lower, arm.upper) * 0.5
    jac = jacobian(arm, ws, q).copy()
    eps = 1e-6
    p0 = fk(arm, ws, q)[:3, 3].copy()
    for j in range(9):
        dq = np.zeros(9)
        dq[j] = eps
        np.testing.assert_allclose((fk(arm, ws, q + dq)[:3, 3] - p0) / eps, jac[:3, j], atol=1e-5)


def test_ik_round_trip_reaches_harvest_pose(arm, rng):
    ws = make_workspace(arm)
    target = harvest_pose(make_row().fruit[0], 0.0)
    result = solve_ik(arm, ws, target, RAIL, rng, IkConfig(n_seeds=8))
    assert result.found and result.seeds_tried == 8
    for q in result.solutions:
        assert arm.within_limits(q)
        dp, dr = pose_error(world_T_base(RAIL) @ fk(arm, ws, q), target)
        assert dp < 1e-3 and dr < 1e-3
        ee_box = world_T_base(RAIL) @ link_poses(arm, ws, q)[-1]
        np.testing.assert_allclose(abs(ee_box[2, 1]), 1.0, atol=1e-3)          # 110 mm side vertical
    # distinct solutions
    sols = result.solutions
    for i in range(len(sols)):
        for j in range(i + 1, len(sols)):
            assert np.max(np.abs(sols[i] - sols[j])) >= IkConfig().distinct


def test_ik_unreachable_returns_empty(arm, rng):
    fruit = make_row(stem_y=2.6).fruit[0]
    result = solve_ik(arm, make_workspace(arm), harvest_pose(fruit, 0.0), RAIL, rng, IkConfig(n_seeds=4))
    assert not result.found
    assert result.solutions.shape == (0, 9)
    assert result.best_position_error > 0.3
