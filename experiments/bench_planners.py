"""`harvest bench planners`: the region-guided planner against RRT, RRT-Connect, TSRRT and KPIECE.

After Chen 2023 §3.2: every planner gets the same problems, the same fast collision checker, the same
time-out (2 s), and the same shortcut smoother on its result (RRT, RRT-Connect and KPIECE are OMPL's;
TSRRT, which OMPL's Python bindings lack, is ours in planning/tsrrt.py); quality is the end effector's
Cartesian path length (m). A problem is a fruit of a seeded sweet-pepper row with its Bac 2015 goal configuration,
planned from the fixed start; problems whose straight joint-space line is already free are skipped
(there is nothing to plan). Each problem is planned once per planner with the same seed.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from harvest.experiments.problems import problems

PLANNERS = ("region_guided", "rrt_connect", "rrt", "tsrrt", "kpiece")


def run_bench(seed: int, runs: int, timeout_s: float, planners=PLANNERS, progress=lambda i, n: None,
              map_source: str = "truth") -> dict:
    """``map_source="perceived"``: problems on the maps the simulated camera builds; a path counts as a
    success only if it is also free in the true row (FCL, dense, the true target left out)."""
    from harvest.planning.collision import DENSE_CHECK_RESOLUTION
    from harvest.planning.ompl_planners import PlannerConfig, plan_rrt_connect
    from harvest.planning.path_metrics import tcp_path_length
    from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided
    from harvest.planning.tsrrt import TsrrtConfig, plan_tsrrt
    from harvest.planning.types import PlanStatus

    results = {p: {"ok": [], "time": [], "tcp": [], "jaic": [], "hits_truth": 0} for p in planners}
    for i, problem in enumerate(problems(seed, runs, map_source)):
        arm, checker, start, goal = problem.arm, problem.checker, problem.start, problem.goal
        plan_seed = seed * 1000 + i + 1
        for name in planners:
            if name == "region_guided":
                res = plan_region_guided(arm, checker, start, goal, np.random.default_rng(plan_seed),
                                         RegionGuidedConfig(timeout_s=timeout_s))
            elif name == "tsrrt":
                res = plan_tsrrt(arm, checker, start, goal, np.random.default_rng(plan_seed), TsrrtConfig(timeout_s=timeout_s))
            else:
                res = plan_rrt_connect(arm, checker, start, goal, plan_seed,
                                       PlannerConfig(algorithm=name, timeout_s=timeout_s))
            r = results[name]
            ok = res.status is PlanStatus.SUCCESS
            if ok and problem.truth is not None and not problem.truth.path_free(res.path, DENSE_CHECK_RESOLUTION):
                ok = False                 # free on the perceived map, not in the true row
                r["hits_truth"] += 1
            r["ok"].append(ok)
            r["time"].append(res.planning_time_s)
            if ok:
                r["tcp"].append(tcp_path_length(arm, res.path))
                r["jaic"].append(res.jaic)
        progress(i + 1, runs)

    def stats(values):
        if not values:
            return {"median": None, "p95": None}
        return {"median": round(float(np.median(values)), 4), "p95": round(float(np.percentile(values, 95)), 4)}

    out = {"runs": len(results[planners[0]]["ok"]), "timeout_s": timeout_s, "seed": seed, "map": map_source,
           "planners": {}}
    for name, r in results.items():
        out["planners"][name] = {"success_rate": round(float(np.mean(r["ok"])), 3) if r["ok"] else 0.0,
                                 "time_s": stats(r["time"]), "tcp_path_m": stats(r["tcp"]),
                                 "jaic": stats(r["jaic"])}
        if map_source != "truth":
            out["planners"][name]["paths_hitting_truth"] = r["hits_truth"]
    return out


def run(args) -> int:
    def progress(i, n):
        if not args.json:
            print(f"\r  problem {i}/{n}", end="", file=sys.stderr, flush=True)

    out = run_bench(args.seed, args.runs, args.timeout, progress=progress, map_source=args.map)
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"\n{out['runs']} problems on {out['map']} maps, time-out {out['timeout_s']} s, same fast checker, "
          f"same shortcut smoother on every path")
    print(f"{'planner':15s} {'success':>8s} {'time median':>12s} {'time p95':>9s} {'EE path median':>15s} {'JAIC':>6s}")
    for name, r in out["planners"].items():
        tcp = r["tcp_path_m"]["median"]
        print(f"{name:15s} {r['success_rate'] * 100:7.0f}% {r['time_s']['median']:11.3f}s {r['time_s']['p95']:8.3f}s "
              f"{'-' if tcp is None else f'{tcp:.3f} m':>15s} {r['jaic']['median'] or 0:6.2f}")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("planners", help="region-guided planner vs RRT, RRT-Connect, TSRRT, KPIECE",
                              description="Chen 2023 §3.2 comparison on generated sweet-pepper problems: success, "
                                          "planning time and end-effector path length, medians.")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows and planners (default 0)")
    p.add_argument("--runs", type=int, default=50, help="problems (default 50, as Chen 2023)")
    p.add_argument("--timeout", type=float, default=2.0, help="planning time-out per planner, s (default 2)")
    p.add_argument("--map", choices=("truth", "perceived"), default="truth",
                   help="plan on the rows' true primitives (default) or on the maps the simulated camera builds "
                        "(a path then succeeds only if it is also free in the true row)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
