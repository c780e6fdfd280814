"""`harvest study azimuth`: Bac 2015 §5.1–5.2 goal-configuration study on a generated sweet-pepper row.

Constrained azimuth (13 angles) and full azimuth (36 angles) over eight robot positions, per fruit of a
seeded row with the ground-truth primitives as the map; Suc_Goal overall and by side, mean φ_Dev by side,
beside the paper's Table 3, Fig. 10 and Fig. 12.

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

import numpy as np

#: Bac 2015 Table 3 (Suc_Goal %), Fig. 10 (narrow spacing, big end effector), Fig. 11 (one robot position)
#: and Fig. 12 (mean φ_Dev).
PAPER = {
    "constrained": {"suc_goal": 0.63, "by_side": {"front": 0.93, "left_right": 0.59, "back": 0.41}},
    "full": {"suc_goal": 0.66},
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
              camera_heights_m: tuple[float, ...] | None = None) -> dict:
    """The study on one seeded row; ``config`` (AzimuthStudyConfig) holds the what-if settings.

    ``map_source="perceived"``: goals are searched on the map the simulated camera builds along the rail
    (:mod:`harvest.experiments.perceived_maps`), for the map fruit matched to each true fruit; a true fruit
    the map missed, or whose goal collides with the true row (FCL, the true target left out), fails.
    ``camera_heights_m``: the platform camera's heights, a frame from each at every stop.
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
    for method, gs in searches.items():
        found, dev, ms = [], [], []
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
    out["wall_s"] = time.perf_counter() - t0
    return out


class FclTruth:
    """Whether a goal found on a perceived map is free in the true row (FCL, the true target left out)."""

    def __init__(self, arm, truth_scene):
        from harvest.planning.collision import FclChecker

        self._fcl = FclChecker(arm, truth_scene, 0.0)

    def free(self, goal, true_instance: int) -> bool:
        self._fcl.retarget(goal.rail_position, exclude_fruit=true_instance)
        return self._fcl.is_free(goal.q)


def _bar(done: int, total: int) -> None:
    width = 30
    k = int(width * done / total)
    sys.stderr.write(f"\r[{'#' * k}{'.' * (width - k)}] {done}/{total} goal searches")
    if done == total:
        sys.stderr.write("\n")
    sys.stderr.flush()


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
    return "\n".join(lines)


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
                      map_source=args.map, camera_heights_m=args.camera_heights)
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
                                          "Suc_Goal and mean φ_Dev by side beside Table 3, Figs 10 and 12.")
    p.add_argument("--seed", type=int, default=0, help="seed of the row and the IK seeds (default 0)")
    p.add_argument("--fruit", type=int, default=158, help="fruit in the row (default 158, Bac 2015)")
    p.add_argument("--spacing", choices=("narrow", "wide"), default="narrow", help="stem spacing (wide = +50 %%)")
    p.add_argument("--ee", choices=("big", "small"), default="big", help="end-effector box (small = −25 %%)")
    p.add_argument("--config", metavar="FILE",
                   help="YAML or TOML what-if file with 'row' (CropRowConfig), 'goal' (GoalSearchConfig) and 'arm' "
                        "(ArmConfig) tables; the flags above still apply on top")
    p.add_argument("--map", choices=("truth", "perceived"), default="truth",
                   help="plan on the row's true primitives (default) or on the map the simulated camera builds "
                        "along the rail (perception and mapping errors then count against Suc_Goal)")
    p.add_argument("--camera-heights", type=_heights, default=None, metavar="Z[,Z...]",
                   help="with --map perceived: the platform camera's heights (m), a frame from each at every "
                        "stop (default 0.7,1.1: the demo robot's scan rig; 0.9 alone: one camera)")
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
