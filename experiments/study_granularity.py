"""`harvest study granularity`: planning time of the region-guided planner against the workspace
decomposition granularity, 2..12 regions per axis (Chen 2023 §3.3, Fig. 9).

The same problems as `harvest bench planners` (fruit of seeded sweet-pepper rows with their Bac 2015
goal, straight line blocked) are planned at each granularity with the same seeds; the paper finds the
time falling from 2 to 6 and rising beyond, flat over 3–6. Granularity 1 (``--min 1``) is the ablation:
one region, positions uniform in the whole box, no exploration order.
"""
from __future__ import annotations

import json
import sys

import numpy as np

from harvest.experiments.problems import planning_problems


def run_study(seed: int, runs: int, granularities: tuple[int, ...], timeout_s: float,
              progress=lambda i, n: None) -> dict:
    from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided
    from harvest.planning.types import PlanStatus

    problems = list(planning_problems(seed, runs))
    table = {}
    for k, g in enumerate(granularities):
        times, ok = [], []
        for i, (arm, checker, start, goal) in enumerate(problems):
            res = plan_region_guided(arm, checker, start, goal, np.random.default_rng(seed * 1000 + i + 1),
                                     RegionGuidedConfig(granularity=g, timeout_s=timeout_s))
            times.append(res.planning_time_s)
            ok.append(res.status is PlanStatus.SUCCESS)
        table[str(g)] = {"success_rate": round(float(np.mean(ok)), 3),
                         "time_s": {"median": round(float(np.median(times)), 4),
                                    "p95": round(float(np.percentile(times, 95)), 4)}}
        progress(k + 1, len(granularities))
    return {"runs": len(problems), "timeout_s": timeout_s, "seed": seed, "granularity": table}


def run(args) -> int:
    grans = tuple(range(args.min, args.max + 1))
    out = run_study(args.seed, args.runs, grans, args.timeout,
                    progress=(lambda i, n: None) if args.json else
                    (lambda i, n: print(f"\r  granularity {i}/{n}", end="", file=sys.stderr, flush=True)))
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"\n{out['runs']} problems, time-out {out['timeout_s']} s (Chen 2023 Fig. 9: time falls 2→6, rises after)")
    print(f"{'cells/axis':>10s} {'success':>8s} {'time median':>12s} {'time p95':>9s}")
    for g, r in out["granularity"].items():
        print(f"{g:>10s} {r['success_rate'] * 100:7.0f}% {r['time_s']['median']:11.3f}s {r['time_s']['p95']:8.3f}s")
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("granularity", help="region-guided planning time vs decomposition granularity",
                              description="Chen 2023 §3.3: region-guided planner at 2..12 regions per axis.")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows and planner (default 0)")
    p.add_argument("--runs", type=int, default=50, help="problems per granularity (default 50, as Chen 2023)")
    p.add_argument("--min", type=int, default=2,
                   help="smallest granularity (default 2; 1 adds the ablation: one region, no guidance)")
    p.add_argument("--max", type=int, default=12, help="largest granularity (default 12)")
    p.add_argument("--timeout", type=float, default=2.0, help="planning time-out, s (default 2)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
