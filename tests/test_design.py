"""Van Henten 2009 design optimisation: kinematics, A*, Eqs 2/8/9, the CLI (harvest design)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from harvest.experiments.design_astar import Grid, GridConfig, build_grid, collision_grid, neighbour_offsets, search
from harvest.experiments.design_criterion import CASE2_CRITERION, CriterionConfig, dexterity, path_length, performance
from harvest.experiments.design_kinematics import (
    Chain,
    KinematicsError,
    collides,
    fk,
    ik,
    jacobian,
    link_collides,
    start_configuration,
    tcp_pose,
)
from harvest.experiments.design_scene import case1_scene, case2_scene

TYPES = ("RRR", "RRP", "RPR", "RPP", "PRR", "PRP", "PPR")


def _chain(types, rng):
    params = tuple(rng.uniform(100, 400) if t == "R" else rng.uniform(-80, 80) for t in types)
    return Chain(types, params, (20.0,) * 3)


def _config(chain, rng, k=5):
    return np.column_stack([rng.uniform(-180, 180, k) if t == "R" else rng.uniform(60, 590, k) for t in chain.types])


@pytest.mark.parametrize("types", TYPES)
def test_jacobian_matches_finite_differences(types):
    rng = np.random.default_rng(1)
    chain = _chain(types, rng)
    q = _config(chain, rng)
    jac = jacobian(chain, q, per_degree=True)
    eps = 1e-5
    for i in range(3):
        dq = np.zeros(3)
        dq[i] = eps
        num = (tcp_pose(chain, q + dq) - tcp_pose(chain, q - dq)) / (2 * eps)
        assert np.allclose(jac[:, :, i], num, atol=1e-5)
    # per radian = per degree × 180/π on R columns
    jr = jacobian(chain, q)
    assert np.allclose(jr[:, :2, chain.revolute], jac[:, :2, chain.revolute] * 180 / np.pi)


@pytest.mark.parametrize("types", TYPES)
def test_ik_recovers_a_known_configuration(types):
    rng = np.random.default_rng(2)
    chain = _chain(types, rng)
    q = _config(chain, rng, 1)[0]
    pose = tcp_pose(chain, q[None])[0]
    sols = ik(chain, pose[:2], pose[2])
    assert len(sols) >= 1
    got = tcp_pose(chain, sols)
    assert np.allclose(got[:, :2], pose[:2], atol=1e-5)
    assert np.allclose((got[:, 2] - pose[2] + 180) % 360 - 180, 0, atol=1e-5)
    wrapped = np.where(chain.revolute, (sols - q + 180) % 360 - 180, sols - q)
    assert np.abs(wrapped).max(axis=1).min() < 1e-4      # the known one is among them


def test_fk_two_link_by_hand():
    chain = Chain("RP", (100.0, 90.0), (10, 10), base=(5.0, 0.0), lower=(-360, 50), upper=(360, 600))
    pts, heads = fk(chain, [[90.0, 50.0]])
    assert np.allclose(pts[0], [[5, 0], [5, 100], [-45, 100]])
    assert np.allclose(heads[0], [90, 180])
    assert np.allclose(start_configuration(chain), [0.0, 50.0])


def test_bad_chain_errors():
    with pytest.raises(KinematicsError, match="R and P"):
        Chain("RXR", (1, 2, 3), (1, 1, 1))
    with pytest.raises(KinematicsError, match="widths"):
        Chain("RR", (1, 2), (1,))


def test_numba_collision_grid_equals_numpy_reference():
    rng = np.random.default_rng(3)
    scene = case2_scene()
    for types in ("RRR", "PRP"):
        chain = _chain(types, rng)
        start = start_configuration(chain)
        grid = build_grid(chain, start, GridConfig(30.0, 100.0))
        got = collision_grid(chain, grid, scene.obstacles)
        axes = [grid.origin[i] + np.arange(s) * grid.step[i] for i, s in enumerate(grid.shape)]
        q = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        assert got.any() and not got.all()
        assert np.array_equal(got.ravel(), collides(chain, q, scene.obstacles))


def test_capsule_touching_distance():
    chain = Chain("R", (100.0,), (20.0,))
    box = np.array([[0.0, 10.5, 50.0, 20.0]])        # 10.5 mm above a horizontal link of radius 10
    assert not link_collides(chain, [[0.0]], box, 0)[0]
    box[0, 1] = 9.5
    assert link_collides(chain, [[0.0]], box, 0)[0]


def _unit_grid(shape):
    return Grid(np.zeros(len(shape)), np.ones(len(shape)), shape, (0,) * len(shape))


def test_astar_diagonal_shortest_path_free_and_with_obstacle():
    grid = _unit_grid((6, 6))
    free = np.ones((6, 6), bool)
    w = np.ones(2)
    r = search(grid, free, np.array([0.0, 0.0]), np.array([[5.0, 3.0]]), np.zeros(1), w)
    assert r.path_length == pytest.approx(3 * np.sqrt(2) + 2)              # 3 diagonal + 2 straight
    assert np.allclose(r.path[0], [0, 0]) and np.allclose(r.path[-1], [5, 3])
    free[1:6, 2] = False                                                   # a wall with a gap at row 0
    r = search(grid, free, np.array([0.0, 0.0]), np.array([[5.0, 4.0]]), np.zeros(1), w)
    assert r.path is not None
    assert all(free[int(a), int(b)] for a, b in r.path)
    # through the gap (0,2): 2 straight to it, then (+5, +2) = 2 diagonal + 3 straight
    assert r.path_length == pytest.approx(2 + 2 * np.sqrt(2) + 3)
    assert any(np.allclose(p, [0, 2]) for p in r.path)
    free[0, 2] = False
    r = search(grid, free, np.array([0.0, 0.0]), np.array([[5.0, 4.0]]), np.zeros(1), w)
    assert r.path is None and not np.isfinite(r.path_length)


def test_astar_picks_goal_by_terminal_cost_and_offsets():
    assert len(neighbour_offsets(3)) == 26
    grid = _unit_grid((8,))
    free = np.ones(8, bool)
    r = search(grid, free, np.array([0.0]), np.array([[2.0], [6.0]]), np.array([10.0, 1.0]), np.ones(1))
    assert r.goal_index == 1 and r.path_length == pytest.approx(6.0)


def test_equations_by_hand():
    chain = Chain("PR", (0.0, 100.0), (10, 10), lower=(50, -360), upper=(600, 360))
    w = CASE2_CRITERION.weights(chain)
    assert np.allclose(w, [0.04, 1.0])
    assert path_length(np.array([[50, 0], [80, 40]]), w) == pytest.approx(np.hypot(6, 40))   # Eq. 2
    # Eq. 8, m = 2: J = [[1, -100 sin θ], [0, 100 cos θ]] at θ = 0 → det J Jᵀ = 100², root 4 → 10
    cfg = CriterionConfig()
    assert dexterity(chain, [[50.0, 0.0]], cfg)[0] == pytest.approx(10.0)
    assert dexterity(chain, [[50.0, 90.0]], cfg)[0] == pytest.approx(0.0, abs=1e-6)           # singular
    assert performance(30.0, 10.0, cfg) == pytest.approx(130.0)                              # Eq. 9


def test_scenes():
    s1, s2 = case1_scene(), case2_scene()
    assert np.allclose(np.diff(s1.stems[:, 0]), 350.0)
    assert s2.goals == {"behind": (0.0, 550.0), "left": (-100.0, 450.0), "right": (100.0, 450.0),
                        "in_front": (0.0, 350.0)}
    side = s2.stems[:, 2] - s2.stems[:, 0]
    assert side[len(side) // 2] > side[0] and len(s2.walls) == 2


def _run_cli(capsys, *argv):
    from harvest.app.cli import main
    try:
        code = main(["design", *argv])
    except SystemExit as exc:
        code = exc.code
    return code, capsys.readouterr()


def test_cli_json_keys_and_workers_identical(capsys):
    argv = ["--case", "2", "--type", "PRR", "--goal", "right,left", "--budget", "7", "--grid-deg", "15",
            "--grid-mm", "50", "--no-pprr", "--json"]
    code, out = _run_cli(capsys, *argv)
    assert code == 0, out.err
    serial = json.loads(out.out)
    assert set(serial) >= {"case", "designs", "best"} and serial["case"] == 2
    for d in serial["designs"]:
        assert set(d) >= {"type", "goal", "performance", "path_length", "dexterity", "parameters"}
        assert d["evaluations"] >= 7
    assert [b["goal"] for b in serial["best"]] == ["left", "right"]
    code, out = _run_cli(capsys, *argv, "--workers", "2")
    assert code == 0, out.err
    parallel = json.loads(out.out)
    assert parallel["designs"] == serial["designs"]


def test_cli_case1_with_pprr(capsys, tmp_path):
    code, out = _run_cli(capsys, "--case", "1", "--type", "RRP", "--budget", "5", "--grid-deg", "15",
                         "--grid-mm", "50", "--json", "--plot", str(tmp_path))
    assert code == 0, out.err
    res = json.loads(out.out)
    assert [e["name"] for e in res["pprr"]] == ["paper PPRR", "project PPRR"]
    assert (tmp_path / "vanhenten_fig6_case1.png").exists()


@pytest.mark.parametrize("argv, message", [
    (["--case", "4"], "invalid choice"),
    (["--case", "2", "--type", "RRR"], "RRR not in the case"),
    (["--case", "1", "--goal", "left"], "case 2 only"),
    (["--case", "2", "--goal", "above"], "above not in the case"),
    (["--case", "1", "--budget", "0"], "an integer >= 1, got 0"),
    (["--case", "1", "--grid-deg", "7"], "does not divide 360"),
])
def test_cli_bad_input(capsys, argv, message):
    code, out = _run_cli(capsys, *argv)
    assert code == 2
    assert message in out.err and "Traceback" not in out.err
