"""`harvest bench collision`: the fast sphere-octree checker against the FCL reference in a dense row.

Random configurations (uniform within the joint limits, from the seed) of the CROPS arm at the middle
of a dense generated sweet-pepper row. Every configuration is checked by the fast checker; FCL checks the
first ``--fcl-configs`` of them (FCL is ~10× slower), and the disagreement counts compare both on exactly
those. Throughputs are medians over ``--repeats`` timed runs, one core. ``goal_search_ms``: the Bac 2015
goal search (13 azimuths × 8 robot positions) of the first ``--goal-fruit`` fruit of the same row.
"""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def run_bench(seed: int, configs: int, fcl_configs: int, repeats: int, fruit: int, goal_fruit: int = 30,
              progress=lambda done, total: None) -> dict:
    """Fast checker against FCL on the same configurations; ``progress(done, total)`` after each timed pass."""
    from harvest.mapping.collision_scene import CollisionScene
    from harvest.planning.collision import FclChecker
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.fast_collision import FastChecker
    from harvest.sim.crop_row import CropRowConfig, generate_crop_row

    row_rng, q_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(2))
    # Dense: plants 0.145 m apart instead of Bac's 0.4 m (2.75 fruit per stem as in Bac 2015), so about
    # 2.8× the stems and fruit per metre of the study's row: a harder scene than the paper's.
    row = generate_crop_row(CropRowConfig(n_fruit=fruit, plant_spacing_m=0.145), row_rng)
    arm = build_crops_arm()
    scene = CollisionScene(row.as_obstacle_map())
    rail = 0.5 * (row.x_range[0] + row.x_range[1])
    fast = FastChecker(arm, scene, rail)
    ref = FclChecker(arm, scene, rail)
    qs = q_rng.uniform(arm.lower, arm.upper, size=(configs, arm.nq))
    fast.check_batch(qs[:8])                      # compile outside the timing
    fast_t, fcl_t = [], []
    free_fast = np.empty(0, bool)
    for _ in range(repeats):
        t0 = time.perf_counter()
        free_fast = fast.check_batch(qs)
        fast_t.append(time.perf_counter() - t0)
        progress(len(fast_t), 2 * repeats + 1)
    n_fcl = min(fcl_configs, configs)
    free_fcl = np.empty(0, bool)
    for _ in range(repeats):
        t0 = time.perf_counter()
        free_fcl = np.fromiter((ref.is_free(q) for q in qs[:n_fcl]), bool, count=n_fcl)
        fcl_t.append(time.perf_counter() - t0)
        progress(repeats + len(fcl_t), 2 * repeats + 1)
    sub = free_fast[:n_fcl]
    gs_ms = _goal_search_ms(arm, scene, row, seed, goal_fruit) if goal_fruit > 0 else []
    progress(2 * repeats + 1, 2 * repeats + 1)
    return {
        "configs": configs,
        "fast": {"checks_per_s": configs / float(np.median(fast_t)), "free_fraction": float(free_fast.mean()),
                 "configs_timed": configs, "safety_zone_m": fast.fast_arm.safety_zone},
        "fcl": {"checks_per_s": n_fcl / float(np.median(fcl_t)), "free_fraction": float(free_fcl.mean()),
                "configs_timed": n_fcl},
        "compared_configs": n_fcl,
        "fast_free_fcl_collides": int(np.sum(sub & ~free_fcl)),
        "fast_collides_fcl_free": int(np.sum(~sub & free_fcl)),
        "repeats": repeats, "seed": seed, "scene_objects": len(scene), "row_fruit": fruit,
        "note": f"FCL timed and compared on the first {n_fcl} of the {configs} configurations",
        "goal_search_ms": {"median": float(np.median(gs_ms)) if gs_ms else None,
                           "p90": float(np.percentile(gs_ms, 90)) if gs_ms else None, "fruit": len(gs_ms),
                           "note": "Bac 2015 goal search per fruit (13 azimuths × 8 robot positions), same row"},
    }


def _goal_search_ms(arm, scene, row, seed: int, n: int) -> list[float]:
    """Goal-search time (ms) of the first ``n`` fruit of the row, constrained azimuth, after a warm-up."""
    from harvest.planning.goal_search import GoalSearch

    gs = GoalSearch(arm, scene)
    rng = np.random.default_rng(seed)
    fruit = row.fruit[:n]
    if not fruit:
        return []
    gs.search(fruit[0], rng)                     # compile outside the timing
    return [gs.search(f, rng).elapsed_s * 1000.0 for f in fruit]


def run(args: argparse.Namespace) -> int:
    if args.configs < 1 or args.fcl_configs < 1 or args.repeats < 1 or args.goal_fruit < 0:
        print("harvest bench collision: --configs, --fcl-configs and --repeats must be >= 1", file=sys.stderr)
        return 2
    from harvest.experiments.progress import eta_progress

    r = run_bench(args.seed, args.configs, args.fcl_configs, args.repeats, args.fruit, args.goal_fruit,
                  eta_progress("timed passes", args.json))
    if args.json:
        print(json.dumps(r))
    else:
        print(f"collision bench, seed {r['seed']}: {r['scene_objects']} scene cylinders, {r['configs']} random configs")
        print(f"  fast (sphere octrees, numba): {r['fast']['checks_per_s']:10.0f} checks/s  "
              f"(free {r['fast']['free_fraction'] * 100:.1f} %, safety zone {r['fast']['safety_zone_m'] * 1000:.1f} mm)")
        print(f"  fcl  (boxes, reference)     : {r['fcl']['checks_per_s']:10.0f} checks/s  "
              f"(free {r['fcl']['free_fraction'] * 100:.1f} %, {r['fcl']['configs_timed']} configs)")
        print(f"  on the same {r['compared_configs']} configs: fast free but FCL collides {r['fast_free_fcl_collides']}, "
              f"fast collides but FCL free {r['fast_collides_fcl_free']}")
        g = r["goal_search_ms"]
        if g["median"] is not None:
            print(f"  goal search (13 azimuths × 8 positions): median {g['median']:.1f} ms, p90 {g['p90']:.1f} ms "
                  f"over {g['fruit']} fruit")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("collision", help="fast sphere-octree checker vs FCL in a dense row",
                              description="Throughput and agreement of the fast batched checker and FCL.")
    p.add_argument("--seed", type=int, default=0, help="seed of the row and the configurations (default 0)")
    p.add_argument("--configs", type=int, default=100_000, help="random configurations (default 100000)")
    p.add_argument("--fcl-configs", type=int, default=20_000, help="of which FCL checks the first N (default 20000)")
    p.add_argument("--repeats", type=int, default=3, help="timed repeats, median reported (default 3)")
    p.add_argument("--fruit", type=int, default=60, help="fruit in the generated row (default 60)")
    p.add_argument("--goal-fruit", type=int, default=30,
                   help="fruit of the row whose goal search is timed (default 30; 0: skip)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
