"""The CROPS arm model: pinocchio FK against an independent modified-DH chain (Bac 2015 Table 1)."""
import numpy as np
import pinocchio as pin
import pytest

from harvest.planning.arm_model import fk, frame_pose, link_poses, make_workspace
from harvest.planning.crops_arm import ArmConfig, build_crops_arm, dh_fk
from harvest.planning.platform import world_T_base


@pytest.fixture(scope="module")
def arm():
    return build_crops_arm()


def test_joint_names_and_limits(arm):
    assert arm.joint_names == tuple(f"q{i}" for i in range(1, 10))
    assert arm.model.nq == 9
    assert arm.prismatic.tolist() == [True] + [False] * 8
    assert np.all(arm.lower < arm.upper)
    assert arm.lower[0] == pytest.approx(-0.35) and arm.upper[0] == pytest.approx(0.45)
    assert arm.velocity_limit.tolist() == [0.4] + [1.0] * 8
    assert arm.acceleration_limit.tolist() == [1.0] + [2.0] * 8


def test_pinocchio_fk_matches_numpy_dh(arm):
    ws = make_workspace(arm)
    rng = np.random.default_rng(7)
    for q in rng.uniform(arm.lower, arm.upper, size=(50, 9)):
        frames = dh_fk(q)
        pin.forwardKinematics(arm.model, ws.data, q)
        for i in range(9):
            np.testing.assert_allclose(ws.data.oMi[i + 1].homogeneous, frames[i], atol=1e-9)
        tcp = frames[-1] @ np.array([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0.26], [0, 0, 0, 1.0]])
        np.testing.assert_allclose(fk(arm, ws, q), tcp, atol=1e-9)


def test_frame9_origin_at_zero(arm):
    frames = dh_fk(np.zeros(9))
    np.testing.assert_allclose(frames[-1][:3, 3], [0.003, 1.562, 0.596], atol=1e-3)
    ws = make_workspace(arm)
    np.testing.assert_allclose(frame_pose(arm, ws, np.zeros(9), arm.model.getFrameId("link9"))[:3, 3],
                               frames[-1][:3, 3], atol=1e-12)


def test_prismatic_joint_lifts_vertically(arm):
    ws = make_workspace(arm)
    q = np.zeros(9)
    p0 = fk(arm, ws, q)[:3, 3].copy()
    q[0] = 0.2
    np.testing.assert_allclose(fk(arm, ws, q)[:3, 3] - p0, [0.0, 0.0, 0.2], atol=1e-12)


def test_world_T_base_maps_base_axes():
    t = world_T_base(1.5)
    np.testing.assert_allclose(t[:3, 3], [1.5, 0.0, 0.0])
    np.testing.assert_allclose(t[:3, :3] @ [0, 1, 0], [1, 0, 0], atol=1e-12)    # base +y -> world +x
    np.testing.assert_allclose(t[:3, :3] @ [1, 0, 0], [0, -1, 0], atol=1e-12)   # base +x -> world -y


def test_link_boxes(arm):
    assert len(arm.link_boxes) == 9
    ee = arm.link_boxes[-1]
    assert ee.name == "ee" and ee.link == 9
    np.testing.assert_allclose(ee.size, [0.17, 0.11, 0.26])
    np.testing.assert_allclose(ee.joint_T_box[:3, 3], [0, 0, 0.13])
    ws = make_workspace(arm)
    poses = link_poses(arm, ws, np.zeros(9))
    assert poses.shape == (9, 4, 4)
    # Every link box at q = 0 contains both its joint origins (segment boxes).
    frames = dh_fk(np.zeros(9))
    for k, box in enumerate(arm.link_boxes[:8]):
        for origin in (frames[k][:3, 3], frames[k + 1][:3, 3]):
            local = np.linalg.inv(poses[k]) @ np.append(origin, 1.0)
            assert np.all(np.abs(local[:3]) <= 0.5 * box.size + 1e-9)
    # Bac 2015 §2.3.1 excluded pairs (0-based 0–2, 4–8, 5–8, 6–8) and adjacent pairs are not checked.
    for pair in ((0, 2), (4, 8), (5, 8), (6, 8), (0, 1), (7, 8)):
        assert pair not in arm.self_collision_pairs


def test_config_validation():
    with pytest.raises(ValueError, match="lower"):
        ArmConfig(lower=(0.0,) * 9, upper=(0.0,) * 9)
