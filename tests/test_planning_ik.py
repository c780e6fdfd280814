"""The one IK solver (harvest.planning.ik) against pinocchio: Jacobian, error, and what each solver returns."""
import numpy as np
import pinocchio as pin
import pytest

from harvest.planning.chain import chain_of, fk_batch
from harvest.planning.harvest_pose import harvest_pose
from harvest.planning.ik import IkConfig, ik_batch, ik_error, position_ik_towards, solve_ik, tcp_jacobian
from harvest.planning.platform import world_T_base
from harvest.planning.robots import build_robot

from test_planning_scenes import make_row

RAIL = 0.4


def _random_q(arm, rng, k):
    lo, hi = np.maximum(arm.lower, -3.0), np.minimum(arm.upper, 3.0)
    return rng.uniform(lo, hi, (k, arm.nq))


@pytest.mark.parametrize("name", ["crops", "pprr", "ur5"])
def test_jacobian_and_error_equal_pinocchios(name, rng):
    """The kernels' Jacobian is pinocchio's LOCAL_WORLD_ALIGNED frame Jacobian of the mounted arm; their
    rotation error is log3(R_target · R_tcpᵀ), their position error the plain difference."""
    arm = build_robot(name)
    chain, data = chain_of(arm), arm.model.createData()
    mount = world_T_base(RAIL)
    rot = np.kron(np.eye(2), mount[:3, :3])             # base-frame twist axes -> world axes
    for q, q_target in zip(_random_q(arm, rng, 20), _random_q(arm, rng, 20)):
        want = rot @ pin.computeFrameJacobian(arm.model, data, q, arm.tcp_frame_id, pin.LOCAL_WORLD_ALIGNED)
        np.testing.assert_allclose(tcp_jacobian(chain, q, mount), want, atol=1e-12)
        current = mount @ fk_batch(chain, q[None])[0]
        target = mount @ fk_batch(chain, q_target[None])[0]
        err = ik_error(chain, q, target, mount)
        np.testing.assert_allclose(err[:3], target[:3, 3] - current[:3, 3], atol=1e-12)
        np.testing.assert_allclose(err[3:], pin.log3(target[:3, :3] @ current[:3, :3].T), atol=1e-9)


@pytest.mark.parametrize("name", ["crops", "ur5"])
def test_ik_batch_solutions_reach_their_targets_by_pinocchios_log6(name, rng):
    arm = build_robot(name)
    chain, data, cfg = chain_of(arm), arm.model.createData(), IkConfig()
    targets = fk_batch(chain, rng.uniform(arm.lower * 0.5, arm.upper * 0.5, (15, arm.nq)))
    res = ik_batch(chain, targets, _random_q(arm, rng, 6), config=cfg)
    assert res.converged.any(axis=1).mean() >= 0.8
    for p, s in zip(*np.nonzero(res.converged)):
        q = res.q[p, s]
        assert arm.within_limits(q)
        pin.framesForwardKinematics(arm.model, data, q)
        twist = pin.log6(data.oMf[arm.tcp_frame_id].actInv(pin.SE3(targets[p])))
        assert np.linalg.norm(twist.angular) < cfg.rotation_tolerance
        assert np.linalg.norm(data.oMf[arm.tcp_frame_id].translation - targets[p][:3, 3]) < cfg.position_tolerance


def test_solve_ik_gives_distinct_solutions_of_the_harvest_pose(rng):
    arm = build_robot("crops")
    chain = chain_of(arm)
    target = harvest_pose(make_row().fruit[0], 0.0)
    res = solve_ik(chain, target, world_T_base(0.0), rng, 8, distinct=0.05)
    assert res.found and res.seeds_tried == 8
    for i, q in enumerate(res.solutions):
        tcp = world_T_base(0.0) @ fk_batch(chain, q[None])[0]
        assert np.linalg.norm(tcp[:3, 3] - target[:3, 3]) < IkConfig().position_tolerance
        assert all(np.max(np.abs(q - other)) >= 0.05 for other in res.solutions[:i])
    far = harvest_pose(make_row(stem_y=2.6).fruit[0], 0.0)
    miss = solve_ik(chain, far, world_T_base(0.0), rng, 4)
    assert not miss.found and miss.solutions.shape == (0, 9) and miss.best_position_error > 0.3


def test_position_ik_reaches_near_targets_and_bounds_far_moves(rng):
    """The planners' step: converges on reachable positions, never moves farther than max_move, stays in
    the limits, and the null-space pull brings the redundant arm nearer the reference configuration."""
    arm = build_robot("crops")
    chain = chain_of(arm)
    reached = 0
    for q0, q1 in zip(_random_q(arm, rng, 30), _random_q(arm, rng, 30)):
        q_near = q0 + 0.1 * (q1 - q0)
        target = fk_batch(chain, q_near[None])[0][:3, 3]
        q = position_ik_towards(chain, q0, target, q1, iterations=60, tolerance_m=0.005, null_space_gain=0.0,
                                max_move=10.0)
        reached += np.linalg.norm(fk_batch(chain, q[None])[0][:3, 3] - target) <= 0.005
        far = position_ik_towards(chain, q0, target + np.array([2.0, 0.0, 0.0]), q1, iterations=60,
                                  tolerance_m=0.005, null_space_gain=0.3, max_move=0.5)
        assert np.linalg.norm(far - q0) <= 0.5 + 1e-9 and arm.within_limits(far)
    assert reached >= 25
    q0, q_ref = _random_q(arm, rng, 2)
    target = fk_batch(chain, q0[None])[0][:3, 3]          # already there: only the null space moves
    free = position_ik_towards(chain, q0, target + 0.02, q_ref, iterations=40, tolerance_m=1e-4,
                               null_space_gain=0.0, max_move=10.0)
    pulled = position_ik_towards(chain, q0, target + 0.02, q_ref, iterations=40, tolerance_m=1e-4,
                                 null_space_gain=0.5, max_move=10.0)
    assert np.linalg.norm(pulled - q_ref) < np.linalg.norm(free - q_ref)


def _position_ik_pinocchio(arm, seed, target, q_ref, iterations, tolerance_m, gain, max_move, damping, max_step):
    """The reference: the same damped least squares written with pinocchio's FK and Jacobian and numpy."""
    model, data = arm.model, arm.model.createData()
    q = np.asarray(seed, float).copy()
    for _ in range(iterations):
        pin.framesForwardKinematics(model, data, q)
        err = target - data.oMf[arm.tcp_frame_id].translation
        if np.linalg.norm(err) <= tolerance_m:
            break
        j = pin.computeFrameJacobian(model, data, q, arm.tcp_frame_id, pin.LOCAL_WORLD_ALIGNED)[:3]
        j_pinv = j.T @ np.linalg.inv(j @ j.T + damping * np.eye(3))
        dq = j_pinv @ err + gain * (q_ref - q - j_pinv @ (j @ (q_ref - q)))
        step = np.max(np.abs(dq))
        if step > max_step:
            dq *= max_step / step
        q = np.clip(q + dq, arm.lower, arm.upper)
        if np.linalg.norm(q - seed) >= max_move:
            break
    d = np.linalg.norm(q - seed)
    return seed + (q - seed) * (max_move / d) if d > max_move else q


def test_position_ik_equals_the_pinocchio_reference(rng):
    arm = build_robot("crops")
    chain, cfg = chain_of(arm), IkConfig()
    for q0, q1 in zip(_random_q(arm, rng, 40), _random_q(arm, rng, 40)):
        target = fk_batch(chain, (q0 + 0.3 * (q1 - q0))[None])[0][:3, 3] + rng.normal(0.0, 0.05, 3)
        ours = position_ik_towards(chain, q0, target, q1, iterations=25, tolerance_m=0.01, null_space_gain=0.3,
                                   max_move=0.8, config=cfg)
        ref = _position_ik_pinocchio(arm, q0, target, q1, 25, 0.01, 0.3, 0.8, cfg.damping, cfg.max_step)
        np.testing.assert_allclose(ours, ref, atol=1e-9)
