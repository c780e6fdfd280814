"""`harvest study azimuth`: Bac 2015 §5.1–5.3 goal-configuration and path study on a generated sweet-pepper row.

Constrained azimuth (13 angles) and full azimuth (36 angles) over eight robot positions, per fruit of a
seeded row with the ground-truth primitives as the map; Suc_Goal overall and by side, mean φ_Dev by side,
beside the paper's Table 3, Fig. 10 and Fig. 12. With ``--plan``, one bi-RRT attempt from the start
configuration to each goal found (:func:`plan_goals`): Suc_Path and Suc_Mot (Eqs 3–4) beside Table 3 and
Table 5's path columns. Measured on seeds 5 and 101 (158 fruit): Suc_Path 100 % constrained (paper 100 %),
92–93 % full (96 %), the full method's failures at back and side fruit it approaches from behind the stem,
so its Suc_Mot gains little or nothing over the constrained one (paper: 64 against 63 %).

Crop density: Bac's row held 165 fruit on 60 stems of 30 plants 0.4 m apart (§2.2.1, §4), 2.75 fruit per
stem; the generated row uses the same (``CropRowConfig.fruit_per_stem``, ``plant_spacing_m``), so both the
fruit per stem and the fruit per metre of row match the paper.

Known gap (measured with the what-ifs in ``configs/study/`` on seeds 101 and 202): the paper's orderings
hold but the generated row is easier than Bac's measured one. Front fruit are always reached (100 % against
93 %), the full method reaches 82–100 % (66 %), and every variant that brings back-side fruit near 41 %
(grasp at the surface, thick stems) leaves left+right at 91–98 % (59 %). Reaching the paper needs frontal
approaches to side fruit blocked about as often as oblique approaches round the stem to back fruit, i.e.
hard obstacles 2–26 cm in front of the stem line at side fruit. Which ones Bac's row had is not in the
paper: it gives each fruit's side, height and stem offset only as statistics, not the 3-D layout of its
165 fruit and 60 stems (Fig. 4), nor the fruit's depth relative to the stem line or fruit-to-fruit spacing.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter

import numpy as np

#: Bac 2015 Table 3 (Suc_Goal, Suc_Path, Suc_Mot), Fig. 10 (narrow spacing, big end effector), Fig. 11 (one
#: robot position), Fig. 12 (mean φ_Dev) and Table 5 (constrained method, one row per stem spacing and end
#: effector: Suc_Path, fruit evaluated, share of paths per ε 0.07/0.05/0.03, planning time s, mean JAIC).
PAPER = {
    "constrained": {"suc_goal": 0.63, "suc_path": 1.00, "suc_mot": 0.63,
                    "by_side": {"front": 0.93, "left_right": 0.59, "back": 0.41}},
    "full": {"suc_goal": 0.66, "suc_path": 0.96, "suc_mot": 0.64},
    "table5": {
        "narrow_big": {"suc_path": 1.00, "fruit_evaluated": 100, "by_epsilon": (0.90, 0.07, 0.03),
                       "time_s": (56, 96), "jaic_raw": 0.73, "jaic_smoothed": 0.91},
        "narrow_small": {"suc_path": 0.99, "fruit_evaluated": 118, "by_epsilon": (0.85, 0.12, 0.03),
                         "time_s": (63, 136), "jaic_raw": 0.74, "jaic_smoothed": 0.93},
        "wide_big": {"suc_path": 0.97, "fruit_evaluated": 118, "by_epsilon": (0.95, 0.05, 0.00),
                     "time_s": (86, 161), "jaic_raw": 0.74, "jaic_smoothed": 0.91},
        "wide_small": {"suc_path": 0.98, "fruit_evaluated": 133, "by_epsilon": (0.95, 0.04, 0.01),
                       "time_s": (97, 227), "jaic_raw": 0.74, "jaic_smoothed": 0.94},
    },
    "full_only": {"goals": 5, "paths": 1},   # §6.1
    "phi_dev_deg": {"front": "< 30", "left_right": "55–75", "back": "> 110"},
    "wide_small_suc_goal": 0.84,
    "fixed_position_suc_goal": 0.61,      # §6.2.2, Fig. 11: P_Robot = 0.3 m only
}
SIDES = ("front", "left_right", "back")


def _side_group(side) -> str:
    from harvest.mapping.types import FruitSide

    return {FruitSide.FRONT: "front", FruitSide.BACK: "back"}.get(side, "left_right")


def run_study(seed: int, n_fruit: int, spacing: str, ee: str, progress=None, config=None,
              map_source: str = "truth",
              camera_heights_m: tuple[float, ...] | None = None, plan: bool = False,
              plan_progress=None) -> dict:
    """The study on one seeded row; ``config`` (AzimuthStudyConfig) holds the what-if settings.

    ``map_source="perceived"``: goals are searched on the map the simulated camera builds along the rail
    (:mod:`harvest.experiments.perceived_maps`), for the map fruit matched to each true fruit; a true fruit
    the map missed, or whose goal collides with the true row (FCL, the true target left out), fails.
    ``camera_heights_m``: the platform camera's heights, a frame from each at every stop.
    ``plan``: also plan a path to every goal found (:func:`plan_goals`, Bac 2015 §5.3) and add Suc_Path,
    Suc_Mot and Table 5's columns per method; the goals are the same with or without it.
    ``progress(done, total)`` is called after each goal search, ``plan_progress(done, total)`` after each plan.
    """
    from dataclasses import replace

    from harvest.experiments.study_azimuth_config import SMALL_EE_SCALE, WIDE_SPACING_SCALE, AzimuthStudyConfig
    from harvest.mapping.collision_scene import CollisionScene
    from harvest.planning.crops_arm import build_crops_arm
    from harvest.planning.goal_search import CONSTRAINED_AZIMUTHS_DEG, FULL_AZIMUTHS_DEG, GoalSearch
    from harvest.sim.crop_row import generate_crop_row

    cfg = config if config is not None else AzimuthStudyConfig()
    t0 = time.perf_counter()
    # Three streams: the first two are those of the truth study (SeedSequence children do not depend on
    # how many are spawned), the third the camera's noise.
    row_rng, search_rng, sense_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3))
    scale = WIDE_SPACING_SCALE if spacing == "wide" else 1.0
    row = generate_crop_row(replace(cfg.row, n_fruit=n_fruit, spacing_scale=cfg.row.spacing_scale * scale), row_rng)
    k = SMALL_EE_SCALE if ee == "small" else 1.0
    arm = build_crops_arm(replace(cfg.arm, ee_width=cfg.arm.ee_width * k, ee_length=cfg.arm.ee_length * k,
                                  ee_height=cfg.arm.ee_height * k))
    truth_scene = CollisionScene(row.as_obstacle_map())
    targets = dict(enumerate(row.fruit))
    perceived = None
    if map_source == "perceived":
        from harvest.experiments.perceived_maps import SensingConfig, match_targets, sense_row

        def sensing(i: int, n: int) -> None:
            if progress:
                sys.stderr.write(f"\rsensing the row: frame {i}/{n}" + ("\n" if i == n else ""))

        how = SensingConfig() if camera_heights_m is None else SensingConfig(camera_heights_m=tuple(camera_heights_m))
        perceived = sense_row(row, sense_rng, how,
                              progress=sensing)
        scene = CollisionScene(perceived.obstacle_map)
        targets = match_targets(perceived.obstacle_map.fruit, row.fruit)
        truth_check = FclTruth(arm, truth_scene)
    elif map_source == "truth":
        scene = truth_scene
    else:
        raise ValueError(f"map_source: must be 'truth' or 'perceived', got {map_source!r}")
    searches = {"constrained": GoalSearch(arm, scene, replace(cfg.goal, azimuths_deg=CONSTRAINED_AZIMUTHS_DEG))}
    searches["full"] = GoalSearch(arm, scene, replace(cfg.goal, azimuths_deg=FULL_AZIMUTHS_DEG),
                                  fast_arm=searches["constrained"].fast_arm)
    groups = [_side_group(f.side) for f in row.fruit]
    out: dict = {"seed": seed, "fruit": n_fruit, "spacing": spacing, "ee": ee, "map": map_source,
                 "n_by_side": {s: groups.count(s) for s in SIDES}}
    if perceived is not None:
        omap = perceived.obstacle_map
        out["perceived"] = {"frames": perceived.frames, "camera_heights_m": list(how.camera_heights_m),
                            "map_fruit": len(omap.fruit), "matched": len(targets),
                            "visible": len(perceived.visible_fruit), "blocking_cells": scene.blocking.counts()}
    total = len(searches) * len(row.fruit)
    done = 0
    n_positions = len(searches["constrained"].config.robot_positions_m)
    goals: dict[str, list] = {}          # per method and fruit: the goal found, or None
    for method, gs in searches.items():
        found, dev, ms = [], [], []
        goals[method] = kept = []
        reasons = {"out_of_reach": 0, "all_collide": 0, "not_perceived": 0, "collides_with_truth": 0}
        at_position = []          # per fruit: a free azimuth exists at each robot position (Fig. 11)
        for i, f in enumerate(row.fruit):
            target = targets.get(i)
            if target is None:    # the map has no fruit here: nothing to search for
                found.append(False)
                at_position.append(np.zeros(n_positions, bool))
                dev.append(0.0)
                reasons["not_perceived"] += 1
                done += 1
                if progress:
                    progress(done, total)
                continue
            r = gs.search(target, search_rng)
            ok = r.found
            if ok and perceived is not None and not truth_check.free(r.goal, f.instance):
                ok = False
                reasons["collides_with_truth"] += 1
            elif not r.found:
                reasons[r.goal.status.value] += 1
            found.append(ok)
            kept.append(r.goal if ok else None)
            at_position.append(r.free_counts > 0)
            dev.append(np.degrees(r.goal.phi_dev))
            ms.append(r.elapsed_s * 1000)
            done += 1
            if progress:
                progress(done, total)
        found_a, dev_a, g = np.array(found), np.array(dev), np.array(groups)
        out[method] = {
            "suc_goal": float(found_a.mean()),
            "by_side": {s: float(found_a[g == s].mean()) if np.any(g == s) else 0.0 for s in SIDES},
            "phi_dev_mean_deg": {s: float(dev_a[(g == s) & found_a].mean()) if np.any((g == s) & found_a) else 0.0
                                 for s in SIDES},
            "by_position": {f"{p:.1f}": float(v) for p, v in
                            zip(gs.config.robot_positions_m, np.mean(at_position, axis=0))},
            "failures": reasons,
            "search_ms_median": float(np.median(ms)) if ms else 0.0,
        }
    if plan:
        stats, has_path = plan_goals(arm, scene, truth_scene, searches, goals, targets, row.fruit, cfg, seed,
                                     plan_progress)
        for method, m in stats.items():
            out[method].update(m)
        # Bac §6.1: fruit only the full method found a goal for, and how many of those got a path
        only = [i for i, (c, f) in enumerate(zip(goals["constrained"], goals["full"])) if f is not None and c is None]
        out["full_only"] = {"goals": len(only), "paths": sum(has_path["full"][i] for i in only)}
    out["wall_s"] = time.perf_counter() - t0
    return out


#: The planning stream's first spawn key: after the row's, the goal search's and the camera's (0, 1, 2).
PLAN_STREAM = 3


def plan_seed(seed: int, method: int, fruit: int) -> int:
    """OMPL's seed (>= 1) of one fruit's plan for one method: its own SeedSequence child of ``seed``
    (spawn key (PLAN_STREAM, method, fruit)), so a plan does not depend on the others or on the goal draws."""
    state = np.random.SeedSequence(int(seed), spawn_key=(PLAN_STREAM, int(method), int(fruit))).generate_state(1)
    return int(state[0] % (2**31 - 2)) + 1


def plan_goals(arm, scene, truth_scene, searches: dict, goals: dict, targets: dict, fruit: list, cfg, seed: int,
               progress=None) -> tuple[dict, dict]:
    """Bac 2015 §5.3: one bi-RRT attempt (:func:`harvest.planning.bi_rrt.plan_bi_rrt`: the ε cascade, 1500
    iterations per stage, divide-and-conquer smoothing) from the start configuration to every goal found,
    per method, seeded by :func:`plan_seed`.

    Checkers: the planner searches and smooths on the fast checker of the map the goal was found on, at the
    goal's rail position; each smoothed path's dense check is FCL on the true row (``final_checker``) at
    ``cfg.plan.final_check_resolution`` per joint (default the pipeline's FCL step), so a path counts only
    if FCL finds it free, and one that collides sends the cascade on to the next ε, which is Bac's rule
    ("if the path contained a collision after path smoothing", §4). The target fruit follows the
    pipeline's rule (:func:`harvest.app.pipeline.planning_checkers`), not Bac's §2.3.2 one that
    ``experiments/problems.py`` uses for the benches (target always left out): it stays an obstacle for the
    path whenever the goal is free of it in both checkers, and is left out only when the goal touches it.
    Why: a path through the target would knock it off its stem before the grasp, and this is the rule the
    stack plans by, so Suc_Path measures what the robot would execute; being the stricter rule, it can only
    lower Suc_Path against the paper. Other departures: Bac checked with one collision model (sphere
    octrees, ten configurations per edge); here two, the conservative fast checker for search and
    smoothing and FCL for the final check, as the pipeline does. Times are OMPL's C++ against Bac's
    Matlab, so only their spread and their ratios between methods compare, not their values.

    Measures: Suc_Path = paths / goals (Eq. 3; 0 when no goal), Suc_Mot = paths / fruit (Eq. 4). Planning
    time is the planner call's wall time (search, smoothing, the FCL check) over the paths found, as
    Table 5's (its per-ε times count paths found), with the sample SD (ddof=1); ``attempt_s`` is over
    every attempt; ``failed`` lists each failed fruit with the planner's reason; ``wall_cap_stages`` counts
    the cascade stages stopped by the planner's wall-clock safety cap rather than its iteration budget.

    Returns, per method, the JSON additions (``suc_path``, ``suc_mot``, ``planning``), and per method and
    fruit whether a path was found.
    """
    from harvest.planning.bi_rrt import plan_bi_rrt
    from harvest.planning.collision import FclChecker
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.types import PlanStatus

    fcl = FclChecker(arm, truth_scene, 0.0)
    total = sum(g is not None for per in goals.values() for g in per)
    done = 0
    stats, has_path = {}, {}
    keys = [f"{e:.2f}" for e in cfg.plan.resolutions]
    for m_index, (method, gs) in enumerate(searches.items()):
        times, raw, smooth, checks, check_s, attempt_s = [], [], [], [], [], []
        by_eps = dict.fromkeys(keys, 0)
        failures: dict[str, int] = {}
        target_kept = wall_caps = 0
        failed: list[dict] = []
        has_path[method] = flags = []
        for i, goal in enumerate(goals[method]):
            if goal is None:
                flags.append(False)
                continue
            rail = goal.rail_position

            def fast_checker(skip: int) -> FastChecker:
                return FastChecker(arm, scene, rail, gs.config.checker, fast_arm=gs.fast_arm,
                                   fast_scene=gs.fast_scene, skip_fruit=skip)

            checker = fast_checker(-1)
            fcl.retarget(rail, exclude_fruit=None)
            if checker.is_free(goal.q) and fcl.is_free(goal.q):
                target_kept += 1
            else:
                checker = fast_checker(targets[i].instance)
                fcl.retarget(rail, exclude_fruit=fruit[i].instance)
            r = plan_bi_rrt(arm, checker, gs.home, goal.q, plan_seed(seed, m_index, i), cfg.plan,
                            final_checker=fcl)
            attempt_s.append(r.planning_time_s)
            wall_caps += r.reason.count("wall-clock cap")
            ok = r.status is PlanStatus.SUCCESS
            if ok:
                times.append(r.planning_time_s)
                raw.append(r.jaic_raw)
                smooth.append(r.jaic)
                checks.append(r.collision_checks)
                check_s.append(r.check_time_s)
                key = f"{r.epsilon:.2f}"
                by_eps[key] = by_eps.get(key, 0) + 1
            else:
                failures[r.status.value] = failures.get(r.status.value, 0) + 1
                failed.append({"fruit": i, "side": _side_group(fruit[i].side), "status": r.status.value,
                               "reason": r.reason})
            flags.append(ok)
            done += 1
            if progress:
                progress(done, total)
        n_goal, n_path = sum(g is not None for g in goals[method]), len(times)
        stats[method] = {
            "suc_path": n_path / n_goal if n_goal else 0.0,
            "suc_mot": n_path / len(goals[method]),
            "planning": {
                "fruit_evaluated": n_goal,
                "paths": n_path,
                "by_epsilon": {k: v / n_path if n_path else 0.0 for k, v in by_eps.items()},
                "time_s": {"mean": _mean(times), "sd": float(np.std(times, ddof=1)) if n_path > 1 else 0.0},
                "jaic_raw": {"mean": _mean(raw)},
                "jaic_smoothed": {"mean": _mean(smooth)},
                "collision_checks_mean": _mean(checks),
                "check_s_mean": _mean(check_s),
                "attempt_s": {"mean": _mean(attempt_s), "max": max(attempt_s, default=0.0)},
                "target_kept": target_kept,
                "wall_cap_stages": wall_caps,
                "failures": failures,
                "failed": failed,
            },
        }
    return stats, has_path


def _mean(values) -> float:
    return float(np.mean(values)) if len(values) else 0.0


class FclTruth:
    """Whether a goal found on a perceived map is free in the true row (FCL, the true target left out)."""

    def __init__(self, arm, truth_scene):
        from harvest.planning.collision import FclChecker

        self._fcl = FclChecker(arm, truth_scene, 0.0)

    def free(self, goal, true_instance: int) -> bool:
        self._fcl.retarget(goal.rail_position, exclude_fruit=true_instance)
        return self._fcl.is_free(goal.q)


def _bar(done: int, total: int, what: str = "goal searches") -> None:
    width = 30
    k = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total} {what}")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


def _plan_bar(done: int, total: int) -> None:
    _bar(done, total, "path plans")


def _human(r: dict) -> str:
    p = PAPER
    c, f = r["constrained"], r["full"]
    lines = [f"Bac 2015 goal-configuration study: seed {r['seed']}, {r['fruit']} fruit "
             f"(front {r['n_by_side']['front']}, left+right {r['n_by_side']['left_right']}, back {r['n_by_side']['back']}), "
             f"{r['spacing']} stem spacing, {r['ee']} end effector, {r.get('map', 'truth')} map"
             + (f", what-if settings from {r['config']}" if "config" in r else ""),
             "",
             "Suc_Goal                            ours   paper (narrow, big)"]

    def row(label: str, ours: float, paper: float | None = None, ref: str = "") -> None:
        theirs = f"{paper * 100:5.0f} %  {ref}" if paper is not None else ""
        lines.append(f"  {label:<32} {ours * 100:4.0f} %  {theirs}".rstrip())

    row("constrained, all", c["suc_goal"], p["constrained"]["suc_goal"], "(Table 3, Fig. 10)")
    row("full, all", f["suc_goal"], p["full"]["suc_goal"], "(Table 3)")
    for s in SIDES:
        row(f"constrained, {s}", c["by_side"][s], p["constrained"]["by_side"][s], "(Fig. 10)")
    for s in SIDES:
        row(f"full, {s}", f["by_side"][s])
    if "0.3" in c["by_position"]:
        spread = c["by_position"].values()
        row("constrained, P_Robot 0.3 m only", c["by_position"]["0.3"], p["fixed_position_suc_goal"],
            f"(Fig. 11; ours over single positions: {min(spread) * 100:.0f}–{max(spread) * 100:.0f} %)")
    lines += ["", "mean φ_Dev (deg)       constrained   full   paper (Fig. 12)"]
    for s in SIDES:
        lines.append(f"  {s:<20} {c['phi_dev_mean_deg'][s]:8.0f}   {f['phi_dev_mean_deg'][s]:6.0f}   {p['phi_dev_deg'][s]}")
    lines += ["", f"(paper, wide spacing + small end effector: all {p['wide_small_suc_goal'] * 100:.0f} %)",
              f"failures constrained: {c['failures']}, full: {f['failures']}",
              f"goal search median: constrained {c['search_ms_median']:.1f} ms, full {f['search_ms_median']:.1f} ms; "
              f"wall {r['wall_s']:.1f} s"]
    if "suc_path" in c:
        lines += [""] + _human_paths(r)
    return "\n".join(lines)


def _human_paths(r: dict) -> list[str]:
    """Table 3's three rows and Table 5's columns per method, the paper's values beside ours."""
    p, c, f = PAPER, r["constrained"], r["full"]
    t5 = p["table5"][f"{r['spacing']}_{r['ee']}"]

    def pct(v: float) -> str:
        return f"{v * 100:4.0f} %"

    lines = ["Table 3                  constrained       full",
             "                         ours   paper     ours   paper"]
    for key, label in (("suc_goal", "Suc_Goal"), ("suc_path", "Suc_Path"), ("suc_mot", "Suc_Mot")):
        lines.append(f"  {label:<20} {pct(c[key])} {pct(p['constrained'][key])}   "
                     f"{pct(f[key])} {pct(p['full'][key])}")
    fo = r["full_only"]
    lines += [f"  goal by the full method only: {fo['goals']} fruit, {fo['paths']} with a path "
              f"(paper §6.1: {p['full_only']['goals']}, {p['full_only']['paths']})", "",
              f"Table 5 (bi-RRT, ε {', '.join(c['planning']['by_epsilon'])}, one attempt per fruit; "
              f"paper: constrained, {r['spacing']} spacing, {r['ee']} end effector; times in s)",
              f"  {'':<28} {'constrained':>17} {'paper':>17} {'full':>17}"]
    cp, fp = c["planning"], f["planning"]

    def line(label: str, ours_c: str, paper: str, ours_f: str) -> None:
        lines.append(f"  {label:<28} {ours_c:>17} {paper:>17} {ours_f:>17}")

    def shares(v) -> str:
        return ", ".join(f"{x * 100:.0f}%" for x in v)

    line("Suc_Path", pct(c["suc_path"]), pct(t5["suc_path"]), pct(f["suc_path"]))
    line("fruit evaluated", str(cp["fruit_evaluated"]), str(t5["fruit_evaluated"]), str(fp["fruit_evaluated"]))
    line("paths per ε", shares(cp["by_epsilon"].values()), shares(t5["by_epsilon"]),
         shares(fp["by_epsilon"].values()))
    line("mean planning time (SD)", f"{cp['time_s']['mean']:.3f} ({cp['time_s']['sd']:.3f})",
         f"{t5['time_s'][0]} ({t5['time_s'][1]})", f"{fp['time_s']['mean']:.3f} ({fp['time_s']['sd']:.3f})")
    line("mean JAIC before smoothing", f"{cp['jaic_raw']['mean']:.2f}", f"{t5['jaic_raw']:.2f}",
         f"{fp['jaic_raw']['mean']:.2f}")
    line("mean JAIC after smoothing", f"{cp['jaic_smoothed']['mean']:.2f}", f"{t5['jaic_smoothed']:.2f}",
         f"{fp['jaic_smoothed']['mean']:.2f}")
    line("mean collision checks", f"{cp['collision_checks_mean']:.0f}", "", f"{fp['collision_checks_mean']:.0f}")
    for method, mp in (("constrained", cp), ("full", fp)):
        sides = Counter(x["side"] for x in mp["failed"])
        lines.append(f"  {method}: failures {mp['failures'] or 'none'}"
                     + (f" (by side: {', '.join(f'{k} {v}' for k, v in sorted(sides.items()))})" if sides else "")
                     + f"; attempts mean {mp['attempt_s']['mean']:.3f} s, longest {mp['attempt_s']['max']:.3f} s; "
                     f"wall-clock cap hit in {mp['wall_cap_stages']} stages; target fruit kept as an obstacle "
                     f"for {mp['target_kept']}/{mp['fruit_evaluated']}")
    return lines


def run(args: argparse.Namespace) -> int:
    if args.fruit < 1:
        print("harvest study azimuth: --fruit must be >= 1", file=sys.stderr)
        return 2
    config = None
    if args.config:
        from harvest.core.config_file import load_config_file
        from harvest.experiments.study_azimuth_config import AzimuthStudyConfig

        config = load_config_file(AzimuthStudyConfig, args.config)
    from harvest.sim.crop_row import CropRowError

    try:
        r = run_study(args.seed, args.fruit, args.spacing, args.ee, progress=_bar, config=config,
                      map_source=args.map, camera_heights_m=args.camera_heights, plan=args.plan,
                      plan_progress=_plan_bar)
    except CropRowError as exc:
        print(f"harvest study azimuth: {exc}", file=sys.stderr)
        return 1
    if args.config:
        r["config"] = str(args.config)
    print(json.dumps(r) if args.json else _human(r))
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("azimuth", help="Bac 2015 constrained vs full azimuth goal study",
                              description="Goal configurations (Bac 2015 §2.3.2, §5.1) for every fruit of a generated "
                                          "row, constrained (13 azimuths) and full (36), eight robot positions; "
                                          "Suc_Goal and mean φ_Dev by side beside Table 3, Figs 10 and 12; with "
                                          "--plan also a path to each goal (§2.3.3–2.3.4, §5.3): Suc_Path and "
                                          "Suc_Mot beside Table 3, and Table 5's columns.")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the row, the IK seeds and, with --plan, the planner (default 0)")
    p.add_argument("--fruit", type=int, default=158, help="fruit in the row (default 158, Bac 2015)")
    p.add_argument("--spacing", choices=("narrow", "wide"), default="narrow", help="stem spacing (wide = +50 %%)")
    p.add_argument("--ee", choices=("big", "small"), default="big", help="end-effector box (small = −25 %%)")
    p.add_argument("--config", metavar="FILE",
                   help="YAML or TOML what-if file with 'row' (CropRowConfig), 'goal' (GoalSearchConfig), 'arm' "
                        "(ArmConfig) and 'plan' (BiRrtConfig, with --plan) tables; the flags above still apply "
                        "on top")
    p.add_argument("--map", choices=("truth", "perceived"), default="truth",
                   help="plan on the row's true primitives (default) or on the map the simulated camera builds "
                        "along the rail (perception and mapping errors then count against Suc_Goal)")
    p.add_argument("--camera-heights", type=_heights, default=None, metavar="Z[,Z...]",
                   help="with --map perceived: the platform camera's heights (m), a frame from each at every "
                        "stop (default 0.7,1.1: the demo robot's scan rig; 0.9 alone: one camera)")
    p.add_argument("--plan", action="store_true",
                   help="also plan a path from the start configuration to every goal found, per method, with "
                        "Bac's bi-RRT (ε 0.07 → 0.05 → 0.03, 1500 iterations per stage, divide-and-conquer "
                        "smoothing; one attempt per fruit, §5.3), a path counting only if a dense FCL check "
                        "passes too: adds Suc_Path, Suc_Mot (Table 3) and Table 5's columns; seeded by --seed")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)


def _heights(text: str) -> tuple[float, ...]:
    """Comma-separated camera heights (m), each in 0.1..2.5."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a comma-separated list of heights in m: {text!r}") from None
    if not values or any(not 0.1 <= v <= 2.5 for v in values):
        raise argparse.ArgumentTypeError(f"camera heights must be 0.1..2.5 m, got {text!r}")
    return values
