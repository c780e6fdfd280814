"""`harvest study granularity`: planning time of the region-guided planner against the workspace
decomposition granularity, 2..12 regions per axis (Chen 2023 §3.3, Fig. 9).

The same problems as `harvest bench planners` (fruit of seeded sweet-pepper rows with their Bac 2015
goal, straight line blocked) are planned at each granularity with the same seeds; the paper finds the
time falling from 2 to 6 and rising beyond, flat over 3–6. Granularity 1 (``--min 1``) is the ablation:
one region, positions uniform in the whole box, no exploration order.

Each granularity is one task (``--workers``/``--dask``): it builds the problems from the seed and plans
them with per-problem seeds, so success, collision checks and path lengths are the same however the tasks are run.
The planner's budget is its samples (``RegionGuidedConfig.max_iterations``); ``--timeout`` is Chen's 2 s
time-out kept as a wall-clock cap, and how often it stopped a plan is reported (``wall_cap_hits``): a plan
stopped by it depends on the machine's load, so its outcome is not reproducible.
"""
from __future__ import annotations

import json
import sys
from dataclasses import dataclass

import numpy as np

from harvest.experiments.problems import planning_problems


@dataclass(frozen=True)
class GranularityTask:
    """One granularity's plans: the problems of ``seed``/``runs``, each planned with its own seed."""

    seed: int
    runs: int
    granularity: int
    timeout_s: float


def plan_granularity(task: GranularityTask) -> dict:
    """Plan every problem at one granularity; per-problem outcomes and the summary of Fig. 9."""
    from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided
    from harvest.planning.types import PlanStatus

    cfg = RegionGuidedConfig(granularity=task.granularity, timeout_s=task.timeout_s)
    times, ok, checks, lengths, caps = [], [], [], [], 0
    for i, (arm, checker, start, goal) in enumerate(planning_problems(task.seed, task.runs)):
        res = plan_region_guided(arm, checker, start, goal, np.random.default_rng(task.seed * 1000 + i + 1), cfg)
        times.append(res.planning_time_s)
        ok.append(res.status is PlanStatus.SUCCESS)
        lengths.append(round(float(res.path_length), 9))
        checks.append(int(res.collision_checks))
        caps += "wall-clock cap" in res.reason
    return {"granularity": task.granularity, "success_rate": round(float(np.mean(ok)), 3),
            "time_s": {"median": round(float(np.median(times)), 4), "p95": round(float(np.percentile(times, 95)), 4)},
            "wall_cap_hits": caps, "succeeded": ok, "path_length": lengths, "collision_checks": checks,
            "times_s": times}


def run_study(seed: int, runs: int, granularities: tuple[int, ...], timeout_s: float,
              progress=lambda i, n: None, runner=None) -> dict:
    from harvest.experiments.tasks import Runner

    tasks = [GranularityTask(seed, runs, g, timeout_s) for g in granularities]
    results = (runner or Runner()).map(plan_granularity, tasks, progress)
    table = {str(r["granularity"]): {k: v for k, v in r.items() if k != "granularity"} for r in results}
    return {"runs": runs, "timeout_s": timeout_s, "seed": seed, "granularity": table}


def plot(out: dict, directory) -> list:
    """Chen 2023 Fig. 9: median planning time (p95 as a bar) and success against cells per axis."""
    from harvest.experiments.plotting import new_figure, save_figure

    fig, ax = new_figure(6.0, 3.6)
    g = [int(k) for k in out["granularity"]]
    med = [r["time_s"]["median"] for r in out["granularity"].values()]
    p95 = [r["time_s"]["p95"] for r in out["granularity"].values()]
    ax.errorbar(g, med, yerr=[np.zeros(len(g)), np.subtract(p95, med)], marker="o", capsize=3,
                label="median (bar to p95)")
    ax.set_xticks(g)
    ax.set_xlabel("regions per axis")
    ax.set_ylabel("planning time (s)")
    ax.set_title(f"Region-guided planning time vs granularity ({out['runs']} problems, seed {out['seed']})")
    twin = ax.twinx()
    twin.plot(g, [r["success_rate"] * 100 for r in out["granularity"].values()], "s--", color="tab:green",
              label="success")
    twin.set_ylabel("success (%)")
    twin.set_ylim(0, 105)
    ax.legend(loc="upper left", fontsize=8)
    twin.legend(loc="lower right", fontsize=8)
    return save_figure(fig, directory, "granularity_time")


def run(args) -> int:
    from harvest.experiments.plotting import draw_or_report
    from harvest.experiments.progress import eta_progress
    from harvest.experiments.tasks import TaskRunnerError, runner_from_args

    if args.runs < 1 or not 1 <= args.min <= args.max or args.timeout <= 0:
        print("harvest study granularity: need --runs >= 1, 1 <= --min <= --max and --timeout > 0", file=sys.stderr)
        return 2
    grans = tuple(range(args.min, args.max + 1))
    try:
        out = run_study(args.seed, args.runs, grans, args.timeout, eta_progress("granularities", args.json),
                        runner_from_args(args))
    except TaskRunnerError as exc:
        print(f"harvest study granularity: {exc}", file=sys.stderr)
        return 2
    if args.plot and draw_or_report(lambda: plot(out, args.plot), "harvest study granularity") is None:
        return 1
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['runs']} problems, time-out {out['timeout_s']} s (Chen 2023 Fig. 9: time falls 2→6, rises after)")
    print(f"{'cells/axis':>10s} {'success':>8s} {'time median':>12s} {'time p95':>9s} {'cap hit':>8s}")
    for g, r in out["granularity"].items():
        print(f"{g:>10s} {r['success_rate'] * 100:7.0f}% {r['time_s']['median']:11.3f}s {r['time_s']['p95']:8.3f}s "
              f"{r['wall_cap_hits']:8d}")
    if args.plot:
        print(f"plot: {args.plot}/granularity_time.png, .svg")
    return 0


def register(subparsers) -> None:
    from harvest.experiments.tasks import add_runner_arguments

    p = subparsers.add_parser("granularity", help="region-guided planning time vs decomposition granularity",
                              description="Chen 2023 §3.3: region-guided planner at 2..12 regions per axis, on the "
                                          "problems of `harvest bench planners`; one task per granularity.")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows and planner (default 0)")
    p.add_argument("--runs", type=int, default=50, help="problems per granularity (default 50, as Chen 2023)")
    p.add_argument("--min", type=int, default=2,
                   help="smallest granularity (default 2; 1 adds the ablation: one region, no guidance)")
    p.add_argument("--max", type=int, default=12, help="largest granularity (default 12)")
    p.add_argument("--timeout", type=float, default=2.0,
                   help="wall-clock cap per plan, s (default 2, Chen 2023's time-out); the budget is the "
                        "planner's samples")
    p.add_argument("--plot", metavar="DIR", help="also draw Chen 2023 Fig. 9 (PNG and SVG) into DIR")
    add_runner_arguments(p)
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
