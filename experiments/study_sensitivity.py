"""`harvest study sensitivity`: Bac 2015 §5.2–5.3 sensitivity analysis (Table 2's S_Stem, D_EE, S_Fruit,
P_Robot and, with ``--plan``, ε) on generated rows, with the paper's statistics beside ours.

Every S_Stem × D_EE combination searches each fruit's goal by the constrained method over the eight robot
positions (:mod:`harvest.experiments.study_azimuth`'s tasks); Suc_Goal counts a fruit when any position gives
a goal (§5.2.1), by side (Fig. 10), and per position (§5.2.2, Fig. 11); the repeated-measures logistic
regression is :mod:`harvest.experiments.sensitivity_stats` (Table 4); with ``--plan`` Bac's bi-RRT plans to
each goal (Table 5).

Repeated measures, and how the wide row is made: the generator drawn again at 1.5× spacing places
different fruit (same seed, 158 fruit: 3–44 of 158 identical, the rest on other sides or heights, because
fruit placement retries depend on the geometry), so that row is not a repeated measure. Bac moved the stems
of one measured row apart (§4: "we tested an increase of 50 %"); here likewise: :func:`spread_stems` moves
every stem, with its wire and its fruit, rigidly along the row so that its base lies 1.5× as far from the
row's start — the generator's own wide geometry (plant pitch and stem gap both ×1.5) for the same draws —
and each fruit keeps its side, height, azimuth and offset to its stem. Each combination uses the same IK
seed stream (common random numbers), so narrow/big is exactly `harvest study azimuth`'s constrained method
for the same seed. Known gap: the generated row is easier than Bac's (see study_azimuth's docstring): front
fruit may be reached in every combination, which separates the logit model (reported, not hidden).

``--from`` sessions: their stem spacing is as recorded, so S_Stem is dropped from the model ("recorded"
replaces narrow/wide in the keys); D_EE and side still vary.
"""
from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace

import numpy as np

from harvest.experiments.sensitivity_stats import PAPER_QIC, PAPER_TABLE4, TERMS
from harvest.experiments.study_azimuth import SIDES, StudyRow, _side_group

#: Bac 2015 Fig. 10 / §6.2.1 (narrow/big by side), Table 5's fruit evaluated / 158 (Suc_Goal of each
#: combination), §6.2.2 / Fig. 11 (spread over single positions, the best single position), Table 5.
PAPER = {
    "suc_goal": {"narrow/big": {"all": 100 / 158, "front": 0.93, "left_right": 0.59, "back": 0.41},
                 "narrow/small": {"all": 118 / 158}, "wide/big": {"all": 118 / 158},
                 "wide/small": {"all": 133 / 158}},
    "n_by_side": {"front": 46, "left_right": 63, "back": 48},
    "position_spread": {"narrow/big": 0.14, "wide/small": 0.07},
    "best_position": {"narrow/big": {"position": "0.3", "suc_goal": 0.61}},
    "table5": {"narrow/big": {"suc_path": 1.00, "fruit_evaluated": 100, "by_epsilon": (0.90, 0.07, 0.03),
                              "time_s": (56, 96), "jaic_raw": 0.73, "jaic_smoothed": 0.91},
               "narrow/small": {"suc_path": 0.99, "fruit_evaluated": 118, "by_epsilon": (0.85, 0.12, 0.03),
                                "time_s": (63, 136), "jaic_raw": 0.74, "jaic_smoothed": 0.93},
               "wide/big": {"suc_path": 0.97, "fruit_evaluated": 118, "by_epsilon": (0.95, 0.05, 0.00),
                            "time_s": (86, 161), "jaic_raw": 0.74, "jaic_smoothed": 0.91},
               "wide/small": {"suc_path": 0.98, "fruit_evaluated": 133, "by_epsilon": (0.95, 0.04, 0.01),
                              "time_s": (97, 227), "jaic_raw": 0.74, "jaic_smoothed": 0.94}},
    "table4": PAPER_TABLE4,
    "qic": PAPER_QIC,
}
STEMS = ("narrow", "wide")
EES = ("big", "small")
#: Bac 2015 §4: the regression's four sides (the Suc_Goal tables group left + right).
FOUR_SIDES = ("front", "right", "left", "back")
#: A fruit's row in the regression's clusters: cluster = row × this + fruit index (fruit within row).
CLUSTER_STRIDE = 100_000


def spread_stems(row, scale: float, start_x: float):
    """``row`` with its stems moved apart by ``scale`` (each stem's base x → start + scale·(x − start)), every
    wire and fruit moving with its stem; returns (stems, wires, fruit) for an ObstacleMap."""
    dx = {s.instance: (scale - 1.0) * (float(s.points[0, 0]) - start_x) for s in row.stems}
    shift = np.array([1.0, 0.0, 0.0])
    stems = tuple(replace(s, points=s.points + dx[s.instance] * shift) for s in row.stems)
    wires = tuple(replace(w, points=w.points + dx[w.instance] * shift) for w in row.wires)
    fruit = tuple(replace(f, centre=f.centre + dx[f.stem_instance] * shift) for f in row.fruit)
    return stems, wires, fruit


def row_geometry(stems, fruit) -> dict:
    """Mean spacing of neighbouring stem bases (m), and fruit pairs or fruit–other-stem pairs that overlap
    (vertical cylinders; the stems' axes at the fruit's height, their collision radius)."""
    base = np.sort([float(s.points[0, 0]) for s in stems])
    c = np.array([f.centre for f in fruit])
    r = np.array([f.width / 2 for f in fruit])
    h = np.array([f.height for f in fruit])
    dxy = np.linalg.norm(c[:, None, :2] - c[None, :, :2], axis=2)
    dz = np.abs(c[:, None, 2] - c[None, :, 2])
    pair = (dxy < r[:, None] + r[None, :]) & (dz < 0.5 * (h[:, None] + h[None, :]))
    overlaps = int(np.triu(pair, 1).sum())
    in_stem = 0
    for f in fruit:
        for s in stems:
            if s.instance == f.stem_instance:
                continue
            axis = np.array([np.interp(f.centre[2], s.points[:, 2], s.points[:, k]) for k in (0, 1)])
            in_stem += bool(np.linalg.norm(f.centre[:2] - axis) < f.width / 2 + s.radius)
    return {"mean_stem_spacing_m": float(np.mean(np.diff(base))) if len(base) > 1 else 0.0,
            "fruit_overlaps": overlaps, "fruit_in_other_stems": int(in_stem)}


def build_rows(seed: int, rows: int, n_fruit: int, cfg) -> tuple[list[dict], dict]:
    """Per row ``seed + k`` (k < ``rows``): {"narrow", "wide"} → StudyRow and its search stream's seed; and
    the rows' geometry (stem spacing, overlaps after moving the stems apart)."""
    from harvest.experiments.study_azimuth import generate_row
    from harvest.experiments.study_azimuth_config import WIDE_SPACING_SCALE
    from harvest.mapping.types import Header, ObstacleMap

    out, geometry = [], {"narrow": [], "wide": []}
    for k in range(rows):
        s = seed + k
        row_ss, search_ss, _ = np.random.SeedSequence(s).spawn(3)    # as study_azimuth.run_study's streams
        row = generate_row(cfg, n_fruit, "narrow", np.random.default_rng(row_ss))
        narrow = row.as_obstacle_map()
        stems, wires, fruit = spread_stems(row, WIDE_SPACING_SCALE, cfg.row.row_start_x_m)
        wide = ObstacleMap(Header(0, "world"), b"", narrow.resolution, stems, wires, fruit)
        geometry["narrow"].append(row_geometry(row.stems, row.fruit))
        geometry["wide"].append(row_geometry(stems, fruit))
        out.append({"narrow": StudyRow(f"seed {s} narrow", narrow, narrow, row.fruit, dict(enumerate(row.fruit))),
                    "wide": StudyRow(f"seed {s} wide", wide, wide, fruit, dict(enumerate(fruit))),
                    "search_seed": search_ss})
    return out, geometry


def recorded_rows(recorded, seed: int) -> list[dict]:
    from harvest.experiments.study_azimuth import recorded_study_row

    return [{"recorded": recorded_study_row(r, k), "search_seed": np.random.SeedSequence(seed + k).spawn(3)[1]}
            for k, r in enumerate(recorded)]


def run_sensitivity(seed: int = 0, n_fruit: int = 158, rows: int = 1, plan: bool = False, config=None,
                    runner=None, recorded=None, progress=None, plan_progress=None) -> dict:
    """The study: per combination Suc_Goal (all, by side), per robot position, φ_Dev; Table 4's GEE; with
    ``plan`` Table 5. ``recorded`` (RecordedRows) replaces the generated rows. Same seed → same result on
    any ``runner``; ``progress``/``plan_progress(done, total)`` as tasks finish."""
    from harvest.experiments.sensitivity_stats import (
        Observation,
        SensitivityStatsError,
        analyse,
        analyse_without_front,
    )
    from harvest.experiments.study_azimuth import (
        plan_fruit,
        plan_stats,
        plan_tasks,
        scaled_arm,
        search_goals,
        search_tasks,
    )
    from harvest.experiments.study_azimuth_config import AzimuthStudyConfig
    from harvest.experiments.tasks import Runner
    from harvest.planning.goal_search import CONSTRAINED_AZIMUTHS_DEG

    cfg = config if config is not None else AzimuthStudyConfig()
    runner = runner if runner is not None else Runner()
    t0 = time.perf_counter()
    if recorded is not None:
        study, geometry, stems = recorded_rows(recorded, seed), None, ("recorded",)
    else:
        study, geometry = build_rows(seed, rows, n_fruit, cfg)
        stems = STEMS
    combos = [(s, e) for s in stems for e in EES]
    goal_cfg = replace(cfg.goal, azimuths_deg=CONSTRAINED_AZIMUTHS_DEG)
    tasks = []
    for stem, ee in combos:
        arm_cfg = scaled_arm(cfg.arm, ee)
        for r in study:
            # the same IK seed stream in every combination (common random numbers: a repeated measure)
            tasks += search_tasks(r[stem], arm_cfg, goal_cfg, np.random.default_rng(r["search_seed"]),
                                  tag=f"{stem}/{ee}")
    results = runner.map(search_goals, tasks, progress)
    per: dict = {}
    for t, res in zip(tasks, results):
        for x in res:
            per[(t.tag, t.row_key, x.index)] = x
    positions = [f"{p:.1f}" for p in goal_cfg.robot_positions_m]
    fruit = [(k, i, f) for k, r in enumerate(study) for i, f in enumerate(r[stems[0]].fruit)]
    groups = np.array([_side_group(f.side) for _, _, f in fruit])
    out: dict = {"seed": seed, "rows": len(study), "fruit": len(fruit), "n_by_side": {s: int(np.sum(groups == s))
                                                                                    for s in SIDES},
                 "n_by_four_sides": {s: sum(f.side.name.lower() == s for _, _, f in fruit) for s in FOUR_SIDES},
                 "combinations": [f"{s}/{e}" for s, e in combos], "stem_factor": "varied" if recorded is None
                 else "as recorded (dropped from the model)",
                 "suc_goal": {}, "by_position": {}, "by_position_summary": {}, "phi_dev": {}}
    if recorded is not None:
        out["from"] = [r.source for r in recorded]
    else:
        out["row_geometry"] = {k: v for k, v in geometry.items()}
    found_by: dict = {}
    obs = []
    for stem, ee in combos:
        key = f"{stem}/{ee}"
        xs = [per.get((key, study[k][stem].key, i)) for k, i, _ in fruit]
        found = np.array([x is not None and x.found for x in xs])
        found_by[key] = found
        at = np.array([x.free_by_position if x is not None else np.zeros(len(positions), bool) for x in xs])
        dev = np.array([np.degrees(x.goal.phi_dev) if x is not None and x.found else np.nan for x in xs])
        dev_pos = np.array([x.dev_by_position_deg if x is not None else np.full(len(positions), np.nan) for x in xs])
        out["suc_goal"][key] = {"all": float(found.mean()), **{s: float(found[groups == s].mean())
                                                               if np.any(groups == s) else 0.0 for s in SIDES}}
        by_pos = {p: float(v) for p, v in zip(positions, at.mean(axis=0))}
        out["by_position"][key] = by_pos
        best = max(by_pos, key=lambda p: (by_pos[p], -abs(float(p) - 0.35)))
        out["by_position_summary"][key] = {"min": min(by_pos.values()), "max": max(by_pos.values()),
                                           "spread": max(by_pos.values()) - min(by_pos.values()),
                                           "best_position": best, "all_positions": float(found.mean())}
        out["phi_dev"][key] = {
            "mean_deg": {s: _nanmean(dev[groups == s]) for s in SIDES},
            "by_position_mean_deg": {s: {p: _nanmean(dev_pos[groups == s, j]) for j, p in enumerate(positions)}
                                     for s in SIDES},
            "per_fruit_deg": {s: [float(v) for v in dev[(groups == s) & found]] for s in SIDES},
        }
        for (k, i, f), ok in zip(fruit, found):
            side = f.side.name.lower()
            if side in FOUR_SIDES:
                obs.append(Observation(k * CLUSTER_STRIDE + i, side, stem, ee, bool(ok)))
    try:
        out["gee"] = analyse(obs)
    except SensitivityStatsError as exc:
        empty = {"beta": None, "se": None, "odds_ratio": None, "ci95": None, "p": None}
        out["gee"] = {"error": str(exc), "terms": {k: dict(empty) for k, *_ in TERMS}, "constant": dict(empty),
                      "qic": {"full": None, "side_only": None}, "separation": {"detected": False}}
    try:
        out["gee"]["without_front"] = analyse_without_front(obs)
    except SensitivityStatsError as exc:
        out["gee"]["without_front"] = {"error": str(exc)}
    if plan:
        ptasks = []
        for c_index, (stem, ee) in enumerate(combos):
            key = f"{stem}/{ee}"
            goals = [per[(key, study[k][stem].key, i)].goal if ok else None
                     for (k, i, _), ok in zip(fruit, found_by[key])]
            ptasks += plan_tasks([r[stem] for r in study], scaled_arm(cfg.arm, ee), goal_cfg, goals, cfg.plan,
                                 seed, c_index, key)
        outcomes = runner.map(plan_fruit, ptasks, plan_progress)
        out["plan"] = {}
        for stem, ee in combos:
            key = f"{stem}/{ee}"
            mine = {it[1]: o for t, res in zip(ptasks, outcomes) for it, o in zip(t.items, res) if it[0] == key}
            goals = [per[(key, study[k][stem].key, i)].goal if ok else None
                     for (k, i, _), ok in zip(fruit, found_by[key])]
            out["plan"][key] = plan_stats(goals, mine, [f for _, _, f in fruit], cfg.plan)[0]
    out["wall_s"] = time.perf_counter() - t0
    return out


def _nanmean(v) -> float | None:
    v = np.asarray(v, float)
    v = v[np.isfinite(v)]
    return float(v.mean()) if len(v) else None


def _num(v, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def human(r: dict) -> str:
    """Tables of the study, the paper's values beside ours."""
    p = PAPER
    n = r["n_by_side"]
    lines = [f"Bac 2015 sensitivity analysis: seed {r['seed']}, {r['rows']} row(s), {r['fruit']} fruit "
             f"(front {n['front']}, left+right {n['left_right']}, back {n['back']}; paper 46, 63, 48), constrained "
             f"method, eight robot positions; S_Stem {r['stem_factor']}"
             + (f"; what-if settings from {r['config']}" if "config" in r else ""), ""]
    if "row_geometry" in r:
        g = r["row_geometry"]
        lines.append("rows: mean stem spacing narrow " + ", ".join(f"{x['mean_stem_spacing_m']:.3f}" for x in g["narrow"])
                     + " m, wide " + ", ".join(f"{x['mean_stem_spacing_m']:.3f}" for x in g["wide"])
                     + " m (paper 0.2, 0.3); after moving the stems apart: fruit overlaps "
                     + ", ".join(str(x["fruit_overlaps"]) for x in g["wide"]) + ", fruit inside another stem "
                     + ", ".join(str(x["fruit_in_other_stems"]) for x in g["wide"]))
        lines.append("")
    lines.append("Suc_Goal (a fruit counts when any robot position gives a goal; paper: Fig. 10, Table 5)")
    lines.append(f"  {'combination':<14}" + "".join(f"{s:>22}" for s in ("all", *SIDES)))
    for key, v in r["suc_goal"].items():
        theirs = p["suc_goal"].get(key, {})
        cells = [f"{v[s] * 100:5.0f} %" + (f" ({theirs[s] * 100:3.0f} %)" if s in theirs else " " * 8)
                 for s in ("all", *SIDES)]
        lines.append(f"  {key:<14}" + "".join(f"{c:>22}" for c in cells))
    lines += ["", "Suc_Goal per robot position P_Robot (m) (§5.2.2, Fig. 11)",
              f"  {'combination':<14}" + "".join(f"{pos:>6}" for pos in next(iter(r["by_position"].values())))
              + "  spread (paper)   all positions"]
    for key, v in r["by_position"].items():
        s = r["by_position_summary"][key]
        paper = p["position_spread"].get(key)
        lines.append(f"  {key:<14}" + "".join(f"{x * 100:5.0f}%" for x in v.values())
                     + f"  {s['spread'] * 100:4.0f} %" + (f" ({paper * 100:.0f} %)" if paper is not None else "      ")
                     + f"      {s['all_positions'] * 100:4.0f} %")
    if "narrow/big" in r["by_position"]:
        s = r["by_position_summary"]["narrow/big"]
        lines.append(f"  narrow/big best single position {s['best_position']} m: "
                     f"{r['by_position']['narrow/big'][s['best_position']] * 100:.0f} %, at 0.3 m "
                     f"{r['by_position']['narrow/big'].get('0.3', 0) * 100:.0f} % (paper: 0.3 m, 61 %; all 63 %)")
    lines += ["", "mean φ_Dev (deg) of the goals, by side (paper Fig. 12: front < 30, left+right 55–75, back > 110)"]
    for key, v in r["phi_dev"].items():
        lines.append(f"  {key:<14}" + "".join(f"{s} {_num(v['mean_deg'][s], '.0f'):>4}   " for s in SIDES))
    lines += [""] + gee_lines(r["gee"])
    if "plan" in r:
        lines += [""] + plan_lines(r["plan"])
    lines += ["", f"wall {r['wall_s']:.1f} s"]
    return "\n".join(lines)


def gee_lines(g: dict) -> list[str]:
    """Table 4 in its layout and order, ours then the paper's, then Bonferroni, QIC and separation."""
    if "error" in g:
        return [f"Table 4: not fitted: {g['error']}"]
    lines = [f"Table 4: repeated-measures logistic regression of Suc_Goal (GEE, binomial, logit, exchangeable "
             f"correlation {g['correlation']:.2f}, {g['n_observations']} observations in {g['n_clusters']} fruit "
             f"clusters; Wald z)",
             f"  {'':<24} {'beta (SE)':>16} {'lower':>8} {'OR':>8} {'upper':>8} {'p':>9} {'p Bonf.':>9}   "
             f"paper: beta (SE)  lower    OR   upper  p"]
    rows = [("Constant", g["constant"], PAPER_TABLE4["constant"])]
    labels = {"side_right_vs_front": "S_Fruit right vs front", "side_left_vs_front": "S_Fruit left vs front",
              "side_back_vs_front": "S_Fruit back vs front", "stem_narrow_vs_wide": "S_Stem narrow vs wide",
              "ee_big_vs_small": "D_EE big vs small"}
    for key, *_ in TERMS:
        if key in g["terms"]:
            rows.append((labels[key], g["terms"][key], PAPER_TABLE4[key]))
    for label, t, pp in rows:
        if t["beta"] is None:
            way = t.get("diverges_to", "±inf")
            way = "undefined, both levels always reached" if way == "indeterminate" else f"β → {way}"
            ours = f"{'not estimable: ' + way + ' (separation)':<71}"
        else:
            ours = (f"{t['beta']:7.2f} ({t['se']:.2f}) {t['ci95'][0]:8.3f} {t['odds_ratio']:8.3f} {t['ci95'][1]:8.3f} "
                    f"{t['p']:9.2g} {_num(t.get('p_bonferroni'), '9.2g') if 'p_bonferroni' in t else '':>9}")
        lines.append(f"  {label:<24} {ours}   {pp['beta']:6.2f} ({pp['se']:.2f}) {pp['ci95'][0]:6.3f} "
                     f"{pp['odds_ratio']:6.3f} {pp['ci95'][1]:6.3f}  {pp['p']}")
    q = g["qic"]
    lines.append(f"  QIC: full model {q['full']:.1f}, side alone {q['side_only']:.1f} (paper 610, 629); "
                 f"QICu {q['qicu_full']:.1f}, {q['qicu_side_only']:.1f}")
    if g["dropped"]:
        lines.append(f"  left out of the model (does not vary): {', '.join(g['dropped'])}")
    s = g["separation"]
    if s["detected"]:
        levels = ", ".join(f"{k}: {v['successes']}/{v['observations']} reached" for k, v in s["by_level"].items())
        lines.append(f"  SEPARATION: {s['observations']} observations are predicted perfectly ({levels}); the "
                     f"terms {', '.join(s['terms'])} have no finite estimate; the others are fitted on the "
                     f"{s['fit_on_observations']} remaining observations")
    scores = [(labels[k], g["terms"][k]["score_test"]) for k, *_ in TERMS
              if k in g["terms"] and "score_test" in g["terms"][k]]
    if scores:
        lines.append("  generalized score tests of the side contrasts (robust; valid under separation, where the Wald "
                     "test is not; not in the paper):")
        for label, t in scores:
            lines.append(f"    {label:<24} χ²(1) {t['statistic']:7.2f}  p {t['p']:9.2g}  p Bonf. {t['p_bonferroni']:9.2g}"
                         + (f"  ({t['note']})" if "note" in t else ""))
    w = g.get("without_front")
    if w is not None:
        if "error" in w:
            lines.append(f"  back vs left+right (front fruit left out; not in the paper): not fitted: {w['error']}")
        else:
            t = w["terms"]["side_back_vs_left_right"]
            what = (f"not estimable: β → {t.get('diverges_to', '±inf')} (separation)" if t["beta"] is None else
                    f"β {t['beta']:.2f} ({t['se']:.2f}), OR {t['odds_ratio']:.3f} [{t['ci95'][0]:.3f}, "
                    f"{t['ci95'][1]:.3f}], p {t['p']:.2g}")
            lines.append(f"  back vs left+right (front fruit left out, adjusted for S_Stem and D_EE; not in the "
                         f"paper, the side contrast separation leaves testable): {what}; "
                         f"{w['n_observations']} observations in {w['n_clusters']} clusters")
    return lines


def plan_lines(plan: dict) -> list[str]:
    """Table 5: ours per combination, the paper's below."""
    lines = ["Table 5: bi-RRT to each goal (one attempt; ε 0.07 → 0.05 → 0.03; times in s, ours OMPL C++, "
             "Bac's Matlab)",
             f"  {'combination':<14} {'Suc_Path':>9} {'fruit':>6} {'paths per ε':>18} {'time mean (SD)':>18} "
             f"{'JAIC raw':>9} {'smoothed':>9}"]
    for key, m in plan.items():
        pl = m["planning"]
        eps = ", ".join(f"{v * 100:.0f}%" for v in pl["by_epsilon"].values())
        lines.append(f"  {key:<14} {m['suc_path'] * 100:7.0f} % {pl['fruit_evaluated']:6d} {eps:>18} "
                     f"{pl['time_s']['mean']:8.3f} ({pl['time_s']['sd']:.3f}) {pl['jaic_raw']['mean']:9.2f} "
                     f"{pl['jaic_smoothed']['mean']:9.2f}")
        t5 = PAPER["table5"].get(key)
        if t5:
            lines.append(f"  {'  paper':<14} {t5['suc_path'] * 100:7.0f} % {t5['fruit_evaluated']:6d} "
                         f"{', '.join(f'{v * 100:.0f}%' for v in t5['by_epsilon']):>18} "
                         f"{t5['time_s'][0]:8d} ({t5['time_s'][1]})   {t5['jaic_raw']:9.2f} {t5['jaic_smoothed']:9.2f}")
        if pl["failures"]:
            lines.append(f"  {'':<14} failures {pl['failures']}")
    return lines


def run(args: argparse.Namespace) -> int:
    from harvest.experiments.progress import eta_progress
    from harvest.experiments.study_azimuth import StudyInputError, finish_study, load_from, study_config
    from harvest.experiments.tasks import TaskRunnerError, runner_from_args
    from harvest.sim.crop_row import CropRowError

    name = "harvest study sensitivity"
    if args.fruit < 1 or args.rows < 1:
        print(f"{name}: --fruit and --rows must be >= 1", file=sys.stderr)
        return 2
    runner = runner_from_args(args)      # --workers is checked by its argument type
    config = study_config(args)
    try:
        recorded = load_from(args.from_files) if args.from_files else None
        r = run_sensitivity(args.seed, args.fruit, args.rows, args.plan, config, runner, recorded,
                            progress=eta_progress("goal-search tasks", args.json),
                            plan_progress=eta_progress("path-plan tasks", args.json))
    except (CropRowError, StudyInputError) as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    except TaskRunnerError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 2
    from harvest.experiments.study_plots import sensitivity_plots

    return finish_study(r, args, name, sensitivity_plots, human)


def register(subparsers) -> None:
    from harvest.experiments.study_azimuth import add_study_arguments

    p = subparsers.add_parser("sensitivity", help="Bac 2015 sensitivity analysis (Tables 4 and 5, Figs 10–12)",
                              description="Bac 2015 §5.2–5.3 on generated rows: every combination of stem spacing "
                                          "(narrow; wide = the same row's stems moved 50 % apart) and end effector "
                                          "(big; small = −25 %), the constrained goal search at eight robot "
                                          "positions for every fruit; Suc_Goal by side (Fig. 10) and per position "
                                          "(Fig. 11), mean φ_Dev (Fig. 12), Table 4's repeated-measures logistic "
                                          "regression (GEE clustered by fruit; odds ratios, 95 % intervals, "
                                          "Bonferroni side contrasts, QIC; separation detected and reported); "
                                          "with --plan Table 5. The paper's values are printed beside ours.")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the first row, its IK seeds and, with --plan, the planner (default 0)")
    p.add_argument("--fruit", type=int, default=158, help="fruit per row (default 158, Bac 2015)")
    p.add_argument("--rows", type=int, default=1,
                   help="generated rows, seeds --seed, --seed+1, ... (default 1, as Bac); fruit are clustered "
                        "within their row")
    p.add_argument("--plan", action="store_true",
                   help="also plan a path to every goal of every combination with Bac's bi-RRT (ε 0.07 → 0.05 → "
                        "0.03, 1500 iterations per stage, divide-and-conquer smoothing, a dense FCL check): Table 5")
    add_study_arguments(p)
    p.set_defaults(func=run)
