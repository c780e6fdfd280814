"""`harvest design --case 1|2|3`: Van Henten et al. 2009's optimal manipulator design (A* + DIRECT), printed
beside the paper's Tables 1, 3 and 4, then the same criterion on the recommended PPRR and the project's arm."""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from harvest.experiments.arguments import positive_float, positive_int
from harvest.experiments.design_astar import GridConfig
from harvest.experiments.design_optimise import CASES, PAPER, DesignError, build_tasks, run_task, with_budget
from harvest.experiments.progress import eta_progress
from harvest.experiments.tasks import TaskRunnerError, add_runner_arguments, runner_from_args

CASE_HELP = ("1: seven three-link types (RRR, RRP, RPR, RPP, PRR, PRP, PPR), base fixed in front of a cucumber "
             "behind the stem, picking angle 135° (Table 1); 2: PPR, PRR, PRP each optimised per goal (left, "
             "right, in front, behind the enlarged stem, virtual walls), base and picking angle free (Tables 3, 4);"
             " 3: one PRR for all four goals, picking angles of Table 4 (§3.3.3)")


def _csv(text: str) -> tuple[str, ...]:
    return tuple(x.strip() for x in text.split(",") if x.strip())


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "design", help="Van Henten 2009: optimal link types and lengths of a cucumber-picking arm (A* + DIRECT)",
        description="Optimise planar three-link manipulators in Van Henten et al. 2009's horizontal-slice "
                    "cucumber scenes: A* in configuration space (orthogonal and diagonal expansion) for the "
                    "path length (Eq. 2), the goal dexterity (Eq. 8), the criterion Eq. 9 (weight 1000), "
                    "DIRECT over the link parameters and base. Prints ours beside the paper's tables.")
    p.add_argument("--case", type=int, choices=(1, 2, 3), required=True, help=CASE_HELP)
    p.add_argument("--type", type=_csv, default=None, metavar="T[,T]",
                   help="optimise only these link types (Case 1: RRR,RRP,RPR,RPP,PRR,PRP,PPR; Case 2: PPR,PRR,PRP)")
    p.add_argument("--goal", type=_csv, default=None, metavar="G[,G]",
                   help="Case 2 only: only these goals (behind, left, right, in_front)")
    p.add_argument("--budget", type=positive_int, default=None, metavar="N",
                   help="DIRECT evaluations per design (default 325, the most the paper's Case 1 used, §3.1.3)")
    p.add_argument("--grid-deg", type=positive_float, default=None, metavar="DEG",
                   help="A* grid step of a rotation (default 5; must divide 360)")
    p.add_argument("--grid-mm", type=positive_float, default=None, metavar="MM", help="A* grid step of a translation (default 10)")
    p.add_argument("--no-pprr", action="store_true",
                   help="skip the evaluation of the paper's recommended PPRR and the project's PPRR arm")
    p.add_argument("--json", action="store_true", help="print one JSON object (no progress bar)")
    p.add_argument("--plot", metavar="DIR", default=None,
                   help="write the optimal designs' motions in the scene (Figs 6, 8, 9) as PNG and SVG to DIR")
    add_runner_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    try:
        runner = runner_from_args(args)
        cfg = CASES[args.case]
        grid = None
        if args.grid_deg is not None or args.grid_mm is not None:
            d = GridConfig()
            grid = GridConfig(args.grid_deg or d.rotation_step_deg, args.grid_mm or d.translation_step_mm)
            if abs(360.0 / grid.rotation_step_deg - round(360.0 / grid.rotation_step_deg)) > 1e-9:
                raise DesignError(f"--grid-deg {grid.rotation_step_deg:g} does not divide 360")
        cfg = with_budget(cfg, args.budget, grid)
        if args.goal and args.case != 2:
            raise DesignError("--goal applies to case 2 only")
        tasks = build_tasks(cfg, args.type, args.goal, pprr=not args.no_pprr)
    except (TaskRunnerError, DesignError) as exc:
        print(f"harvest design: {exc}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    try:
        results = runner.map(run_task, tasks, eta_progress(f"design case {args.case}", args.json))
    except TaskRunnerError as exc:
        print(f"harvest design: {exc}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    designs = [r for r in results if r.label not in ("paper PPRR", "project PPRR")]
    extras = [r for r in results if r.label in ("paper PPRR", "project PPRR")]
    out = report(args.case, designs, extras, wall, runner.describe())
    if args.plot:
        from harvest.experiments.design_plots import plot_case
        from harvest.experiments.plotting import draw_or_report

        best = designs if args.case != 2 else [r for r in designs if r.types == "PRR"]
        out["plots"] = draw_or_report(lambda: plot_case(args.case, cfg.scene(), best, args.plot), "harvest design")
        if out["plots"] is None:
            return 1
    if args.json:
        print(json.dumps(out, allow_nan=False, default=float))
    else:
        print_human(out)
    return 0


def _num(x):
    return None if x is None or not np.isfinite(x) else round(float(x), 2)


def _design_json(r) -> dict:
    return {"type": r.types, "goal": r.goal, "performance": _num(r.performance), "path_length": _num(r.path_length),
            "dexterity": _num(r.dexterity), "parameters": r.parameters, "evaluations": r.evaluations,
            "paper_performance": r.paper_performance, "paper_design_ours": _num(r.paper_design_ours),
            "base_mm": [round(b, 1) for b in r.chain.base],
            "per_goal": [{"goal": e.goal, "performance": _num(e.performance), "path_length": _num(e.path_length),
                          "dexterity": _num(e.dexterity), "path_nodes": 0 if e.path is None else len(e.path),
                          "failure": e.reason or None} for e in r.per_goal]}


def report(case: int, designs, extras, wall_s: float, where: str) -> dict:
    """The JSON object: ``case``, ``designs``, ``best`` (one entry per goal) and what else we measured."""
    goals = sorted({r.goal for r in designs}, key=lambda g: ("behind", "left", "right", "in_front", "all").index(g))
    best = []
    for g in goals:
        rs = sorted((r for r in designs if r.goal == g), key=lambda r: r.performance)
        ranking = [r.types for r in rs]
        paper_rank = None
        if case in (1, 2):
            paper = {r.types: r.paper_performance for r in rs}
            paper_rank = sorted(paper, key=paper.get)
        best.append({"goal": g, "type": rs[0].types, "performance": _num(rs[0].performance), "ranking": ranking,
                     "paper_ranking": paper_rank})
    return {"case": case, "designs": [_design_json(r) for r in designs], "best": best,
            "pprr": [dict(_design_json(r), name=r.label) for r in extras],
            "paper": {1: PAPER["table1"], 2: {"table3": PAPER["table3"], "table4": PAPER["table4"]},
                      3: PAPER["case3"]}[case],
            "wall_s": round(wall_s, 1), "runner": where}


def print_human(out: dict) -> None:
    case = out["case"]
    print(f"Van Henten 2009 case {case} ({out['runner']}, {out['wall_s']:.0f} s)")
    print(f"{'type':6} {'goal':9} {'P ours':>8} {'P paper':>8} {'paper design, ours':>19} {'path':>8} {'dext':>7} "
          f"{'evals':>5}  parameters")
    for d in out["designs"]:
        pp = "" if d["paper_performance"] is None else f"{d['paper_performance']:.0f}"
        pd = "" if d["paper_design_ours"] is None else f"{d['paper_design_ours']:.0f}"
        print(f"{d['type']:6} {d['goal']:9} {_fmt(d['performance'])} {pp:>8} {pd:>19} {_fmt(d['path_length'])} "
              f"{_fmt(d['dexterity'], 7)} {d['evaluations']:>5}  "
              + ", ".join(f"{k}={v:g}" for k, v in d["parameters"].items()))
    for b in out["best"]:
        print(f"best at {b['goal']}: {b['type']}  ranking {' < '.join(b['ranking'])}"
              + (f"  (paper: {' < '.join(b['paper_ranking'])})" if b["paper_ranking"] else ""))
    for e in out["pprr"]:
        goals = ", ".join(f"{g['goal']} {_fmt(g['performance'], 0).strip()}" for g in e["per_goal"])
        print(f"{e['name']}: P = {_fmt(e['performance']).strip()} ({goals})")
    for p in out.get("plots", []):
        print(f"wrote {p}")


def _fmt(x, w: int = 8) -> str:
    return f"{'–':>{w}}" if x is None else f"{x:>{w}.1f}"
