"""Issue #11 deliverables 5 and 6: `harvest bench mapping`, and `--map perceived` for the planner bench and
the azimuth study (the map the simulated camera builds instead of the row's true primitives)."""
import json
import subprocess
import sys

import numpy as np
import pytest

from harvest.experiments.bench_mapping import run_bench as bench_mapping
from harvest.experiments.bench_planners import run_bench as bench_planners
from harvest.experiments.perceived_maps import match_targets, sense_row, unexplained_obstacles_blocked
from harvest.experiments.study_azimuth import run_study
from harvest.mapping.cell_obstacles import CellWorldConfig
from harvest.mapping.collision_scene import CollisionScene, CollisionSceneConfig
from harvest.sim.clutter import ClutterConfig
from harvest.sim.crop_row import CropRowConfig, generate_crop_row

MAPPING_KEYS = {"fusion_frame_ms", "fruit_precision", "fruit_recall", "fruit_centre_error_m", "fruit_side_accuracy",
                "stem_radius_error_m", "map_precision", "map_recall", "unexplained_obstacles_blocked",
                "octree_leaves"}


def test_bench_mapping_reports_every_key_and_the_collision_world_blocks_the_clutter():
    out = bench_mapping(seed=707, views=2, n_fruit=2)
    assert MAPPING_KEYS <= set(out)
    assert set(out["fusion_frame_ms"]) == {"median", "p95"} and out["fusion_frame_ms"]["median"] > 0
    assert set(out["fruit_centre_error_m"]) == {"median", "p95"} and set(out["stem_radius_error_m"]) == {"median"}
    for k in ("fruit_precision", "fruit_recall", "map_precision", "map_recall", "unexplained_obstacles_blocked"):
        assert 0.0 <= out[k] <= 1.0, k
    # The feature: what fitting rejects (stubs, a loose wire, a box) is still an obstacle.
    assert out["unexplained_obstacles_blocked"] == 1.0, out["unexplained_obstacles"]
    assert out["octree_leaves"] > 0 and out["map_cubes"]["occupied"] > 0


def test_the_primitives_alone_miss_clutter_the_map_cells_block():
    row = generate_crop_row(CropRowConfig(n_fruit=3, clutter=ClutterConfig()), np.random.default_rng(31))
    sensed = sense_row(row, np.random.default_rng(32))
    shares = {}
    for name, cells in (("cells", CellWorldConfig()), ("primitives", CellWorldConfig(enabled=False))):
        scene = CollisionScene(sensed.obstacle_map, CollisionSceneConfig(inflation=0.01, cells=cells))
        shares[name] = unexplained_obstacles_blocked(scene, row, sensed.obstacle_map.resolution)[0]
    assert shares["cells"] == 1.0 and shares["primitives"] < 1.0, shares
    assert len(match_targets(sensed.obstacle_map.fruit, row.fruit)) == len(row.fruit)


def test_azimuth_study_on_the_perceived_map_counts_misses_and_truth_collisions():
    truth = run_study(5, 6, "narrow", "big")
    seen = run_study(5, 6, "narrow", "big", map_source="perceived")
    assert truth["map"] == "truth" and seen["map"] == "perceived"
    assert seen["n_by_side"] == truth["n_by_side"]                   # the same row
    assert seen["perceived"]["frames"] > 0 and seen["perceived"]["map_fruit"] >= 1
    for method in ("constrained", "full"):
        f = seen[method]["failures"]
        assert set(f) == {"out_of_reach", "all_collide", "not_perceived", "collides_with_truth"}
        assert 0.0 <= seen[method]["suc_goal"] <= 1.0
        missed = round((1 - seen[method]["suc_goal"]) * 6)
        assert missed == sum(f.values())                             # every failure has its reason


def test_planner_bench_on_perceived_maps_checks_paths_against_the_true_row():
    out = bench_planners(606, 2, 2.0, planners=("rrt_connect",), map_source="perceived")
    assert out["map"] == "perceived" and out["runs"] == 2
    r = out["planners"]["rrt_connect"]
    assert 0.0 <= r["success_rate"] <= 1.0 and r["paths_hitting_truth"] >= 0


@pytest.mark.parametrize("cmd", [["bench", "planners"], ["study", "azimuth"]])
def test_an_unknown_map_source_is_refused_with_the_choices(cmd):
    p = subprocess.run([sys.executable, "-m", "harvest.app.cli", *cmd, "--map", "guessed"], capture_output=True,
                       text=True)
    assert p.returncode == 2 and "truth" in p.stderr and "perceived" in p.stderr and "Traceback" not in p.stderr


def test_bench_mapping_json_on_the_command_line():
    p = subprocess.run([sys.executable, "-m", "harvest.app.cli", "bench", "mapping", "--json", "--seed", "3",
                        "--views", "1", "--fruit", "1"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    assert MAPPING_KEYS <= set(json.loads(p.stdout))
    bad = subprocess.run([sys.executable, "-m", "harvest.app.cli", "bench", "mapping", "--views", "0"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--views" in bad.stderr and "Traceback" not in bad.stderr


def test_the_study_senses_from_every_camera_height_given():
    one = run_study(8, 3, "narrow", "big", map_source="perceived", camera_heights_m=(0.9,))
    two = run_study(8, 3, "narrow", "big", map_source="perceived")      # the demo robot's rig by default
    assert two["perceived"]["frames"] == 2 * one["perceived"]["frames"]
    assert two["perceived"]["camera_heights_m"] == [0.7, 1.1] and one["perceived"]["camera_heights_m"] == [0.9]
    bad = subprocess.run([sys.executable, "-m", "harvest.app.cli", "study", "azimuth", "--camera-heights", "0.9,x"],
                         capture_output=True, text=True)
    assert bad.returncode == 2 and "--camera-heights" in bad.stderr and "Traceback" not in bad.stderr
