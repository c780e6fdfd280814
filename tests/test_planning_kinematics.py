"""Harvest poses and the pinocchio Jacobian (the batched IK is tests/test_planning_ik.py)."""
import numpy as np
import pytest

from harvest.planning.arm_model import fk, make_workspace
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.harvest_pose import approach_axis, harvest_pose, harvest_poses
from harvest.planning.kinematics import jacobian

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
