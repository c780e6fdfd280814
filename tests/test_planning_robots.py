"""PPRR cucumber arm and a URDF arm from example-robot-data: batched FK against pinocchio's own."""
import numpy as np
import pinocchio as pin
import pytest

from harvest.planning.chain import chain_of, fk_batch
from harvest.planning.ik import ik_batch
from harvest.planning.robots import UrdfArmConfig, build_pprr_arm, build_robot, example_urdf_path, load_urdf_arm


@pytest.mark.parametrize("name", ["ur5", "pprr", "crops"])
def test_fk_matches_pinocchio(name, rng):
    arm = build_robot(name)
    data = arm.model.createData()
    lo, hi = np.maximum(arm.lower, -3.0), np.minimum(arm.upper, 3.0)
    qs = rng.uniform(lo, hi, (30, arm.nq))
    ours = fk_batch(chain_of(arm), qs)
    for q, t in zip(qs, ours):
        pin.framesForwardKinematics(arm.model, data, q)
        np.testing.assert_allclose(t, data.oMf[arm.tcp_frame_id].homogeneous, atol=1e-12)


def test_urdf_loads_from_package():
    arm = load_urdf_arm(UrdfArmConfig(str(example_urdf_path("ur5")), "tool0"))
    assert arm.nq == 6 and arm.model.frames[arm.tcp_frame_id].name == "tool0"


def test_pprr_is_van_henten_geometry():
    arm = build_pprr_arm()
    q = np.array([0.3, 0.4, 0.0, 0.0])
    t = fk_batch(chain_of(arm), q[None])[0]
    np.testing.assert_allclose(t[:3, 3], [0.3 + 0.499 + 0.223, 0.0, 0.4], atol=1e-12)


def test_ik_batch_recovers_reachable_poses(rng):
    arm = build_robot("crops")
    ch = chain_of(arm)
    q_true = rng.uniform(arm.lower * 0.5, arm.upper * 0.5, (20, 9))
    targets = fk_batch(ch, q_true)
    res = ik_batch(ch, targets, rng.uniform(arm.lower, arm.upper, (20, 8, 9)))
    assert res.converged.any(axis=1).mean() >= 0.8
    solved = fk_batch(ch, res.q[res.converged])
    np.testing.assert_allclose(solved[:, :3, 3], targets[np.nonzero(res.converged)[0], :3, 3], atol=2e-3)


def test_ik_stall_rule_gives_up_only_on_what_would_not_converge(rng):
    """Stopping stalled starts keeps the reachable poses solved and leaves out-of-reach ones unsolved."""
    from harvest.planning.ik import IkConfig

    arm = build_robot("crops")
    ch = chain_of(arm)
    q_true = rng.uniform(arm.lower * 0.5, arm.upper * 0.5, (30, 9))
    targets = fk_batch(ch, q_true)
    far = targets[:10].copy()
    far[:, 0, 3] += 5.0                                   # 5 m beyond any reach
    seeds = rng.uniform(arm.lower, arm.upper, (40, 4, 9))
    all_targets = np.concatenate([targets, far])
    full = ik_batch(ch, all_targets, seeds, config=IkConfig(stall_window=0))
    stall = ik_batch(ch, all_targets, seeds, config=IkConfig(stall_window=10))
    assert not stall.converged[30:].any() and not full.converged[30:].any()
    # a stalled start is one that was going nowhere: (almost) every start full iteration solves, stall solves
    assert stall.converged[:30].sum() >= 0.9 * full.converged[:30].sum()
    assert stall.converged[:30].any(axis=1).sum() >= full.converged[:30].any(axis=1).sum() - 1
    with pytest.raises(ValueError, match="stall"):
        IkConfig(stall_ratio=0.0)
