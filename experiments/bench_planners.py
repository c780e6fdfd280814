"""`harvest bench planners`: the region-guided planner against RRT, RRT-Connect, TSRRT, KPIECE and Bac's bi-RRT,
on the same problems, repeats, scenes, checker, time-out and timers (issue #13 item 3; Chen 2023 §3.1–3.2).

Problems: fruit of seeded sweet-pepper rows with their Bac 2015 goal configuration, planned from the fixed
start (straight joint-space line blocked; :mod:`harvest.experiments.problems`), and one Chen 2023 Fig. 6-style
scene of obstacle blocks (:mod:`harvest.experiments.chen_scene`). Each problem is planned ``repeats`` times per
planner, each time on a perturbed scene (Chen §3.1: the obstacles re-placed at random at each planning,
start and goal kept free) with a seed derived from (seed, scene, problem, repeat); every planner gets the
same instance and the same seed, so results pair up.

Fairness: every planner plans on the same fast checker with the same per-joint edge resolution and is
timed by the same boundaries (search, smoothing, its own dense check: ``PlanResult``'s timers; collision
checks counted by its checker); then the bench runs the final dense FCL check (the exact reference on the
scene planned on, target left out) on every path, timed the same way, and a path counts as a success only
if it passes. Reported time = the plan call's wall time + that FCL check. Success and time are over all
(problem, repeat) pairs; quality (end-effector path length, JAIC before and after smoothing, checks) over
the pairs every planner solved, so no planner is judged on only the easy ones; paired ratios to RRT-Connect
(tool path over the common successes, time over the plannings both solved) carry 95 % cluster-bootstrap
intervals (:mod:`harvest.experiments.paired_stats`; the clusters are the problems, whose repeats share a
row and a goal, or the plannings when a scene has one problem, as the Chen scene: each is then its own
perturbed scene and seed, Chen's unit of repetition). The ablation plans the
same instances with ``RegionGuidedConfig(granularity=1)`` (one region: unguided workspace sampling).

JSON: the top-level keys describe the row problems (the Chen scene when ``--scene chen``); ``scenes.row`` and
``scenes.chen`` hold one such block per scene. ``planners.<name>.jaic`` is the smoothed JAIC (=
``jaic_smoothed``); ``tcp_path_m``, ``jaic``, ``jaic_raw``, ``jaic_smoothed`` and ``checks`` are over the
common successes (``common_successes`` pairs); ``own_successes`` has the same over each planner's own.
``paired.<name>`` has ``tcp_path_ratio_vs_rrt_connect`` (common successes), the same ``_both_solved`` (the
pairs that planner and RRT-Connect solved) and ``time_ratio_vs_rrt_connect`` (both solved).

Departures: Chen plans 50 times on one scene; the row problems are ``runs`` × ``repeats`` instead, the Chen
scene ``chen_repeats`` times. Bac's bi-RRT is budgeted by iterations (1500 per stage); here its wall-clock
cap per stage is the time-out over the stages, so no planner gets more than the common time-out.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from collections import Counter
from dataclasses import dataclass, field, fields

import numpy as np

from harvest.experiments.arguments import non_negative_float, positive_float, positive_int
from harvest.experiments.paired_stats import BootstrapConfig, mcnemar_exact, paired_ratio, paired_test
from harvest.experiments.problems import ROW_SHIFT_M, PerturbationConfig, perturbed, problems

__all__ = ["PLANNERS", "BASELINE", "SCENES", "Targets", "BenchConfig", "run_bench", "plan_once"]

PLANNERS = ("region_guided", "rrt_connect", "rrt", "tsrrt", "kpiece", "bi_rrt")
#: The planner every paired ratio is taken against.
BASELINE = "rrt_connect"
SCENES = ("row", "chen")
_SCENE_IDS = {"row": 0, "chen": 1}
#: A failed planning whose search ran at least this share of the time-out counts as cut by the wall clock
#: (the search checks the clock between samples or iterations, so it stops a little past it, never much before).
WALL_CLOCK_CAP_SHARE = 0.98


@dataclass(frozen=True, slots=True)
class Targets:
    """Issue #13's targets (the bench reports whether they hold; it asserts nothing): region-guided success
    >= RRT-Connect's and >= ``success_min``; its time median <= ``time_median_s`` and p95 <= ``time_p95_s``
    per fruit, smoothing and the planner's own final check included (the plan call; the bench's FCL
    reference check is reported beside it); the upper end of its paired tool-path ratio to
    RRT-Connect <= ``tcp_ratio_max``; faster than TSRRT (upper end of the paired time ratio, over the
    plannings both solved, < 1); every planner's smoothed JAIC median >= ``jaic_min`` (Bac 2015 Table 5:
    0.91–0.94 after smoothing; over the common successes, each planner's own when there are none)."""

    success_min: float = 0.98
    time_median_s: float = 0.05
    time_p95_s: float = 0.3
    tcp_ratio_max: float = 0.8
    jaic_min: float = 0.90


@dataclass(frozen=True, slots=True)
class BenchConfig:
    """One bench run. ``runs``: row problems; ``repeats``: plannings per row problem and planner;
    ``chen_repeats``: plannings of the Chen scene (Chen 2023 §3.2: 50); ``timeout_s``: the time-out of every
    planner (Chen: 2 s); ``scene``: "row", "chen" or "both"; ``map_source``: the rows' "truth" or
    "perceived" maps (perceived maps are not perturbed: repeats change the seed only); ``row_shift_m``: the
    rows' perturbation radius (0: none); ``smoother``: every planner's smoother (default the stack's
    DEFAULT_SMOOTHER for all, as Chen 2023 §3.2 smooths every planner's path alike; None: each planner's
    own default, reported); ``ablation``: also plan the granularity-1 ablation."""

    seed: int = 0
    runs: int = 50
    repeats: int = 5
    chen_repeats: int = 50
    timeout_s: float = 2.0
    planners: tuple[str, ...] = PLANNERS
    scene: str = "both"
    map_source: str = "truth"
    row_shift_m: float = ROW_SHIFT_M
    smoother: str | None = "dc_partial_dc"      # = planning.smoothing.DEFAULT_SMOOTHER (checked in the tests)
    ablation: bool = True
    perturbation: PerturbationConfig = field(default_factory=PerturbationConfig)
    bootstrap: BootstrapConfig = field(default_factory=BootstrapConfig)
    targets: Targets = field(default_factory=Targets)

    def __post_init__(self):
        for f in ("runs", "repeats", "chen_repeats"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"BenchConfig.{f}: an int >= 1, got {v!r}")
        if not self.timeout_s > 0:
            raise ValueError(f"BenchConfig.timeout_s: must be > 0, got {self.timeout_s}")
        planners = tuple(self.planners)
        unknown = [p for p in planners if p not in PLANNERS]
        if not planners or unknown or len(set(planners)) != len(planners):
            raise ValueError(f"BenchConfig.planners: distinct names from {PLANNERS}, got {planners}")
        object.__setattr__(self, "planners", planners)
        if self.scene not in (*SCENES, "both"):
            raise ValueError(f"BenchConfig.scene: 'row', 'chen' or 'both', got {self.scene!r}")
        if self.map_source not in ("truth", "perceived"):
            raise ValueError(f"BenchConfig.map_source: 'truth' or 'perceived', got {self.map_source!r}")
        if not np.isfinite(self.row_shift_m) or self.row_shift_m < 0:
            raise ValueError(f"BenchConfig.row_shift_m: must be >= 0 m, got {self.row_shift_m}")
        if self.smoother is not None:
            from harvest.planning.smoothing import SMOOTHERS

            if self.smoother not in SMOOTHERS:
                raise ValueError(f"BenchConfig.smoother: one of {SMOOTHERS}, got {self.smoother!r}")

    @property
    def scenes(self) -> tuple[str, ...]:
        return SCENES if self.scene == "both" else (self.scene,)


def _configured(cls, **values):
    """``cls(**values)``, ``smoother`` only when ``cls`` has that field and it is not None."""
    if values.get("smoother") is None or "smoother" not in {f.name for f in fields(cls)}:
        values.pop("smoother", None)
    return cls(**values)


def _planner_call(name: str, timeout_s: float, smoother: str | None, granularity: int | None = None):
    """(plan(arm, checker, start, goal, seed) -> PlanResult, the smoother it uses) for a planner name."""
    from harvest.planning.smoothing import DEFAULT_SMOOTHER

    if name == "region_guided":
        from harvest.planning.region_guided import RegionGuidedConfig, plan_region_guided

        extra = {} if granularity is None else {"granularity": granularity}
        cfg = _configured(RegionGuidedConfig, timeout_s=timeout_s, smoother=smoother, **extra)
        return (lambda arm, ch, s, g, seed: plan_region_guided(arm, ch, s, g, np.random.default_rng(seed), cfg),
                getattr(cfg, "smoother", DEFAULT_SMOOTHER))
    if name == "tsrrt":
        from harvest.planning.tsrrt import TsrrtConfig, plan_tsrrt

        cfg = _configured(TsrrtConfig, timeout_s=timeout_s, smoother=smoother)
        return (lambda arm, ch, s, g, seed: plan_tsrrt(arm, ch, s, g, np.random.default_rng(seed), cfg),
                getattr(cfg, "smoother", DEFAULT_SMOOTHER))
    if name == "bi_rrt":
        from harvest.planning.bi_rrt import BiRrtConfig, plan_bi_rrt

        stages = len(BiRrtConfig().resolutions)
        cfg = _configured(BiRrtConfig, stage_timeout_s=timeout_s / stages, smoother=smoother)
        return (lambda arm, ch, s, g, seed: plan_bi_rrt(arm, ch, s, g, seed, cfg)), cfg.smoother
    from harvest.planning.ompl_planners import PlannerConfig, plan_rrt_connect

    cfg = _configured(PlannerConfig, algorithm=name, timeout_s=timeout_s, smoother=smoother)
    return (lambda arm, ch, s, g, seed: plan_rrt_connect(arm, ch, s, g, seed, cfg)), cfg.smoother


def plan_once(plan, problem, seed: int, timeout_s: float | None = None) -> dict:
    """One planning of ``problem`` by ``plan`` (from :func:`_planner_call`) with the bench's final dense FCL
    check: a record of success, timers (s), checks and path quality. ``capped``: the planning failed after
    its search ran the whole ``timeout_s``, i.e. the wall clock, not the planner's budget, ended it (a result
    that a busier machine can change)."""
    from harvest.planning.collision import DENSE_CHECK_RESOLUTION
    from harvest.planning.path_metrics import tcp_path_length
    from harvest.planning.types import PlanStatus

    checks0, fcl0 = problem.checker.n_checks, problem.fcl.n_checks
    t0 = time.perf_counter()
    res = plan(problem.arm, problem.checker, problem.start, problem.goal, seed)
    plan_s = time.perf_counter() - t0
    rec = {"ok": False, "status": res.status.value, "plan_s": plan_s, "fcl_s": 0.0,
           "solve_s": res.solve_time_s, "smooth_s": res.smoothing_time_s, "check_s": res.check_time_s,
           "checks": res.collision_checks or problem.checker.n_checks - checks0, "fcl_checks": 0,
           "jaic_raw": res.jaic_raw, "jaic": res.jaic, "tcp": None, "epsilon": res.epsilon,
           "fcl_rejected": False, "truth_rejected": False,
           "capped": bool(timeout_s is not None and res.status is not PlanStatus.SUCCESS
                          and res.solve_time_s >= WALL_CLOCK_CAP_SHARE * timeout_s)}
    if res.status is PlanStatus.SUCCESS:
        t1 = time.perf_counter()
        free = problem.fcl.path_free(res.path, DENSE_CHECK_RESOLUTION)
        rec["fcl_s"] = time.perf_counter() - t1
        rec["fcl_checks"] = problem.fcl.n_checks - fcl0
        rec["fcl_rejected"] = not free
        if free and problem.truth is not None and not problem.truth.path_free(res.path, DENSE_CHECK_RESOLUTION):
            rec["truth_rejected"] = True   # free on the perceived map, not in the true row (not timed: an oracle)
        rec["ok"] = free and not rec["truth_rejected"]
        if rec["ok"]:
            rec["tcp"] = tcp_path_length(problem.arm, res.path)
    rec["time_s"] = plan_s + rec["fcl_s"]
    return rec


def _plan_seed(seed: int, scene: str, problem: int, repeat: int) -> int:
    """A planner seed in [1, 2³¹) from (seed, scene, problem, repeat): distinct per instance, shared by planners."""
    return int(np.random.SeedSequence([seed, _SCENE_IDS[scene], problem, repeat]).generate_state(1)[0]) % (2**31 - 1) + 1


def _stats(values) -> dict:
    v = [x for x in values if x is not None]
    if not v:
        return {"median": None, "p95": None}
    return {"median": round(float(np.median(v)), 4), "p95": round(float(np.percentile(v, 95)), 4)}


def _scene_problems(scene: str, config: BenchConfig):
    """(problems, repeats) of one scene."""
    if scene == "chen":
        from harvest.experiments.chen_scene import chen_problem

        return [chen_problem()], config.chen_repeats
    return list(problems(config.seed, config.runs, config.map_source, config.row_shift_m)), config.repeats


def _run_scene(scene: str, config: BenchConfig, progress) -> dict:
    """Plan every instance of one scene with every planner (and the ablation); the scene's summary."""
    calls = {name: _planner_call(name, config.timeout_s, config.smoother) for name in config.planners}
    ablation_call, ablation_error = None, None
    if config.ablation and "region_guided" not in calls:
        ablation_error = "region_guided not among the planners: nothing to pair the ablation with"
    elif config.ablation:
        try:
            ablation_call = _planner_call("region_guided", config.timeout_s, config.smoother, granularity=1)
        except ValueError as exc:            # a region-guided planner that does not accept granularity 1
            ablation_error = str(exc)
    plist, repeats = _scene_problems(scene, config)
    records: dict[str, list[dict]] = {name: [] for name in calls}
    ablation: list[dict] = []
    clusters, redraws, infeasible, nominal, straight_free = [], 0, 0, 0, 0
    for i, problem in enumerate(plist):
        for k in range(repeats):
            inst = perturbed(problem, np.random.default_rng([config.seed, _SCENE_IDS[scene], i, k, 1]),
                             config.perturbation)
            redraws += inst.redraws
            infeasible += inst.infeasible_redraws
            nominal += inst.nominal
            straight_free += inst.straight_line_free
            seed = _plan_seed(config.seed, scene, i, k)
            for name, (plan, _) in calls.items():
                records[name].append(plan_once(plan, inst.problem, seed, config.timeout_s))
            if ablation_call is not None:
                ablation.append(plan_once(ablation_call[0], inst.problem, seed, config.timeout_s))
            clusters.append(i if len(plist) > 1 else k)   # one problem (the Chen scene): its plannings
            progress(scene, i + 1, len(plist), k + 1, repeats)
    perturbable = plist[0].perturb is not None and config.perturbation.enabled
    radius = float(plist[0].perturb.radius_m) if perturbable else 0.0   # StemShift and BlockShift name it
    out = _summarise(records, np.asarray(clusters), config, {name: s for name, (_, s) in calls.items()})
    out = {"runs": len(plist), "repeats": repeats, "plans": len(clusters), **out,
           "perturbation": {"radius_m": radius, "redrawn": int(redraws), "redrawn_infeasible": int(infeasible),
                            "nominal_instances": int(nominal), "straight_line_free": int(straight_free)}}
    if config.ablation:
        out["ablation"] = ({"error": ablation_error} if ablation_call is None else
                           _ablation(records["region_guided"], ablation, np.asarray(clusters), config))
    out["targets"] = _targets(out, config.targets)
    # Each planner's own successes and every planning's time, for the distributions (``--plot``).
    out["distributions"] = {n: {"tcp_path_m": [round(r["tcp"], 4) for r in rs if r["ok"]],
                                "time_s": [round(r["time_s"], 4) for r in rs]} for n, rs in records.items()}
    return out


def _summarise(records: dict[str, list[dict]], clusters: np.ndarray, config: BenchConfig,
               smoothers: dict[str, str]) -> dict:
    """Per-planner figures, common successes and the paired ratios to the baseline."""
    names = list(records)
    ok = np.array([[r["ok"] for r in records[n]] for n in names]).reshape(len(names), -1)
    common = ok.all(axis=0)
    planners = {}
    for n in names:
        rs = records[n]
        own = [r for r in rs if r["ok"]]
        com = [r for r, c in zip(rs, common) if c]
        found = [r for r in rs if r["status"] == "success"]       # found a path (before the FCL check)
        entry = {
            "success_rate": round(float(np.mean([r["ok"] for r in rs])), 3) if rs else 0.0,
            "successes": len(own), "plans": len(rs), "smoother": smoothers[n],
            "time_s": _stats(r["time_s"] for r in rs),
            "plan_call_s": _stats(r["plan_s"] for r in rs),
            "solve_time_s": _stats(r["solve_s"] for r in rs),
            "smoothing_time_s": _stats(r["smooth_s"] for r in found),
            "check_time_s": _stats(r["check_s"] for r in found),
            "fcl_check_s": _stats(r["fcl_s"] for r in found),
            **_quality(com),
            "fcl_checks": _stats(r["fcl_checks"] for r in com),
            "own_successes": _quality(own),
            "failures": dict(Counter(r["status"] for r in rs if r["status"] != "success")),
            "fcl_rejected": sum(r["fcl_rejected"] for r in rs),
            "wall_clock_cap_hits": sum(r["capped"] for r in rs),
        }
        entry["jaic"] = entry["jaic_smoothed"]          # the pre-#13 key: JAIC after smoothing
        if config.map_source != "truth":
            entry["paths_hitting_truth"] = sum(r["truth_rejected"] for r in rs)
        eps = Counter(f"{r['epsilon']:g}" for r in own if r["epsilon"] > 0)
        if eps:
            entry["epsilon"] = dict(sorted(eps.items(), reverse=True))
        planners[n] = entry
    paired = {}
    if BASELINE in records:
        for n in names:
            if n != BASELINE:
                paired[n] = {"tcp_path_ratio_vs_rrt_connect": paired_ratio(
                                 [r["tcp"] for r, c in zip(records[n], common) if c],
                                 [r["tcp"] for r, c in zip(records[BASELINE], common) if c], clusters[common],
                                 config.bootstrap),
                             "tcp_path_ratio_vs_rrt_connect_both_solved": _pair_ratio(
                                 records[n], records[BASELINE], "tcp", clusters, config.bootstrap),
                             "time_ratio_vs_rrt_connect": _time_ratio(records[n], records[BASELINE], clusters,
                                                                      config.bootstrap)}
    if "region_guided" in records and "tsrrt" in records:
        paired.setdefault("region_guided", {})["time_ratio_vs_tsrrt"] = _time_ratio(
            records["region_guided"], records["tsrrt"], clusters, config.bootstrap)
    return {"common_successes": int(common.sum()), "planners": planners, "paired": paired}


def _pair_ratio(a: list[dict], b: list[dict], key: str, clusters: np.ndarray, bootstrap: BootstrapConfig) -> dict:
    """Paired ratio of ``key`` a/b over the plannings both a and b solved (more pairs than the common successes
    of every planner, when one planner solves few)."""
    both = np.array([x["ok"] and y["ok"] for x, y in zip(a, b)], bool)
    return paired_ratio([x[key] for x, k in zip(a, both) if k], [y[key] for y, k in zip(b, both) if k],
                        clusters[both], bootstrap)


def _time_ratio(a: list[dict], b: list[dict], clusters: np.ndarray, bootstrap: BootstrapConfig) -> dict:
    """Paired time ratio a/b over the plannings both solved (a planner that fails fast is not faster)."""
    return _pair_ratio(a, b, "time_s", clusters, bootstrap)


def _ablation(guided: list[dict], ablated: list[dict], clusters: np.ndarray, config: BenchConfig) -> dict:
    """Region-guided (as configured) against its granularity-1 ablation on the same instances and seeds:
    success by exact McNemar, time over all plannings (a failure costs the robot its time too), tool path
    over the plannings both solved (``both_solved``), each by Wilcoxon signed-rank and a paired ratio."""
    out = {"planner": "region_guided", "ablation": "granularity=1 (one region: unguided workspace sampling)",
           "ablation_success_rate": round(float(np.mean([r["ok"] for r in ablated])), 3),
           "ablation_time_s": _stats(r["time_s"] for r in ablated),
           "ablation_tcp_path_m": _stats(r["tcp"] for r in ablated)}
    g_ok = np.array([r["ok"] for r in guided])
    a_ok = np.array([r["ok"] for r in ablated])
    both = g_ok & a_ok
    g_time, a_time = np.array([r["time_s"] for r in guided]), np.array([r["time_s"] for r in ablated])
    g_tcp = np.array([r["tcp"] for r, b in zip(guided, both) if b], float)
    a_tcp = np.array([r["tcp"] for r, b in zip(ablated, both) if b], float)
    out["success"] = {**mcnemar_exact(g_ok, a_ok), "guided_rate": round(float(g_ok.mean()), 3),
                      "ablation_rate": round(float(a_ok.mean()), 3)}
    out["both_solved"] = int(both.sum())
    out["time_s"] = {**paired_test(g_time, a_time),
                     "ratio_guided_vs_ablation": paired_ratio(g_time, a_time, clusters, config.bootstrap)}
    out["tcp_path_m"] = {**paired_test(g_tcp, a_tcp),
                         "ratio_guided_vs_ablation": paired_ratio(g_tcp, a_tcp, clusters[both], config.bootstrap)}
    ps = [p for p in (out["success"]["p_value"], out["time_s"]["p_value"], out["tcp_path_m"]["p_value"])
          if p is not None]
    out["significant_at_0.05"] = bool(ps) and min(ps) < 0.05
    return out


def _quality(rows: list[dict]) -> dict:
    """Path quality over ``rows`` (plannings): tool path, JAIC before and after smoothing, collision checks."""
    return {"tcp_path_m": _stats(r["tcp"] for r in rows), "jaic_raw": _stats(r["jaic_raw"] for r in rows),
            "jaic_smoothed": _stats(r["jaic"] for r in rows), "checks": _stats(r["checks"] for r in rows)}


def _targets(scene: dict, t: Targets) -> dict:
    """Issue #13's targets on one scene's figures: value(s) and whether each holds (None: not measurable)."""
    p = scene["planners"]
    rg, rc, ts = p.get("region_guided"), p.get(BASELINE), p.get("tsrrt")
    out = {}
    if rg is not None:
        base = rc["success_rate"] if rc is not None else None
        out["region_guided_success"] = {
            "value": rg["success_rate"], "rrt_connect": base, "min": t.success_min,
            "holds": rg["success_rate"] >= t.success_min and (base is None or rg["success_rate"] >= base)}
        med, p95 = rg["time_s"]["median"], rg["time_s"]["p95"]
        # The target is per fruit "including smoothing": the plan call (search, smoothing and the planner's own
        # dense check). The bench's extra FCL reference check (~50 µs per configuration, the same for every
        # planner) is shown beside it, not counted against the target.
        pmed, pp95 = rg["plan_call_s"]["median"], rg["plan_call_s"]["p95"]
        out["region_guided_time"] = {"plan_call_median_s": pmed, "plan_call_p95_s": pp95,
                                     "max_median_s": t.time_median_s, "max_p95_s": t.time_p95_s,
                                     "with_fcl_check_median_s": med, "with_fcl_check_p95_s": p95,
                                     "holds": pmed is not None and pmed <= t.time_median_s and pp95 <= t.time_p95_s}
        ratio = scene["paired"].get("region_guided", {}).get("tcp_path_ratio_vs_rrt_connect")
        if ratio is not None:
            hi = ratio["ci95"][1]
            out["region_guided_tcp_ratio"] = {"median": ratio["median"], "ci95_high": hi, "max": t.tcp_ratio_max,
                                              "holds": None if hi is None else hi <= t.tcp_ratio_max}
        if ts is not None:
            tr = scene["paired"]["region_guided"]["time_ratio_vs_tsrrt"]
            out["region_guided_faster_than_tsrrt"] = {
                "time_ratio_median": tr["median"], "ci95_high": tr["ci95"][1],
                "region_guided_median_s": med, "tsrrt_median_s": ts["time_s"]["median"],
                "holds": None if tr["ci95"][1] is None else tr["ci95"][1] < 1.0}
    # an absolute property of each planner's smoothed paths: over the common successes, else its own
    over = "common" if scene["common_successes"] else "own"
    jaics = {n: (r["jaic_smoothed"] if over == "common" else r["own_successes"]["jaic_smoothed"])["median"]
             for n, r in p.items()}
    out["jaic_smoothed"] = {"medians": jaics, "over": f"{over} successes", "min": t.jaic_min,
                            "holds": None if any(v is None for v in jaics.values())
                            else all(v >= t.jaic_min for v in jaics.values())}
    return out


def run_bench(config: BenchConfig | int, runs: int | None = None, timeout_s: float = 2.0,
              planners: tuple[str, ...] = PLANNERS, progress=None, map_source: str = "truth") -> dict:
    """The bench's JSON object (see the module docstring for its layout) for ``config``; ``progress(scene,
    problem, problems, repeat, repeats)`` after each instance.

    The positional form ``run_bench(seed, runs, timeout_s, planners=..., progress=..., map_source=...)`` is the
    call of before issue #13 and keeps its meaning: the row problems only, each planned once, no ablation
    (``progress(i, n)`` after each problem)."""
    if isinstance(config, BenchConfig) and runs is not None:
        raise TypeError("run_bench: a BenchConfig carries runs; pass progress by keyword")
    if not isinstance(config, BenchConfig):
        legacy = progress
        config = BenchConfig(seed=int(config), runs=runs, repeats=1, timeout_s=timeout_s, planners=planners,
                             scene="row", map_source=map_source, ablation=False)
        progress = None if legacy is None else (lambda scene, i, n, k, kk: legacy(i, n))
    if progress is None:
        progress = lambda scene, i, n, k, kk: None  # noqa: E731
    scenes = {s: _run_scene(s, config, progress) for s in config.scenes}
    top = scenes["row"] if "row" in scenes else scenes["chen"]
    return {**top, "timeout_s": config.timeout_s, "seed": config.seed, "map": config.map_source,
            "scene": config.scene, "baseline": BASELINE, "describes": "row" if "row" in scenes else "chen",
            "scenes": scenes}


# ---- text output ----

def _f(v, fmt: str, unit: str = "") -> str:
    return "-" if v is None else f"{v:{fmt}}{unit}"


def _print_scene(name: str, s: dict) -> None:
    pert = s["perturbation"]
    print(f"\n== {name}: {s['runs']} problem(s) × {s['repeats']} repeat(s) = {s['plans']} plannings per planner; "
          f"obstacles re-placed within {pert['radius_m']:g} m ({pert['redrawn']} draws redrawn, "
          f"{pert['nominal_instances']} nominal, {pert['straight_line_free']} with the straight line free)")
    print(f"quality over the {s['common_successes']} pairs every planner solved; time = plan call + final FCL check")
    print(f"{'planner':14s} {'success':>7s} {'time med':>9s} {'p95':>7s} {'solve':>7s} {'smooth':>7s} {'check':>7s} "
          f"{'FCL':>7s} {'checks':>7s} {'EE path':>8s} {'JAIC raw':>8s} {'JAIC':>5s}  {'EE ratio vs RRT-C [95% CI]':>27s}")
    for n, r in s["planners"].items():
        ratio = s["paired"].get(n, {}).get("tcp_path_ratio_vs_rrt_connect")
        rtxt = "-" if ratio is None or ratio["median"] is None else \
            f"{ratio['median']:.2f} [{ratio['ci95'][0]:.2f}, {ratio['ci95'][1]:.2f}]"
        print(f"{n:14s} {r['success_rate'] * 100:6.1f}% {_f(r['time_s']['median'], '.3f', 's'):>9s} "
              f"{_f(r['time_s']['p95'], '.3f', 's'):>7s} {_f(r['solve_time_s']['median'], '.3f'):>7s} "
              f"{_f(r['smoothing_time_s']['median'], '.3f'):>7s} {_f(r['check_time_s']['median'], '.3f'):>7s} "
              f"{_f(r['fcl_check_s']['median'], '.3f'):>7s} {_f(r['checks']['median'], '.0f'):>7s} "
              f"{_f(r['tcp_path_m']['median'], '.2f', 'm'):>8s} {_f(r['jaic_raw']['median'], '.2f'):>8s} "
              f"{_f(r['jaic_smoothed']['median'], '.2f'):>5s}  {rtxt:>27s}")
    print("the same over each planner's own successes (not comparable between planners: easy problems favour "
          "planners that solve only those):")
    for n, r in s["planners"].items():
        o = r["own_successes"]
        print(f"  {n:14s} {r['successes']:4d} solved  EE path {_f(o['tcp_path_m']['median'], '.2f', ' m'):>7s}  "
              f"JAIC raw {_f(o['jaic_raw']['median'], '.2f'):>4s}  JAIC {_f(o['jaic_smoothed']['median'], '.2f'):>4s}  "
              f"checks {_f(o['checks']['median'], '.0f'):>6s}  failures {json.dumps(r['failures'])}, "
              f"{r['fcl_rejected']} rejected by FCL, {r['wall_clock_cap_hits']} cut by the wall-clock time-out")
    ab = s.get("ablation")
    if ab is not None:
        if "success" not in ab:
            print(f"ablation: {ab.get('error')}")
        else:
            sc, tm, tc = ab["success"], ab["time_s"], ab["tcp_path_m"]
            tr, cr = tm["ratio_guided_vs_ablation"], tc["ratio_guided_vs_ablation"]
            print(f"ablation (region_guided vs {ab['ablation']}): success {sc['guided_rate'] * 100:.1f}% vs "
                  f"{sc['ablation_rate'] * 100:.1f}% (McNemar p {sc['p_value']:.3g}); time ratio "
                  f"{_f(tr['median'], '.2f')} [{_f(tr['ci95'][0], '.2f')}, {_f(tr['ci95'][1], '.2f')}] (Wilcoxon p "
                  f"{_f(tm['p_value'], '.3g')}); EE path ratio {_f(cr['median'], '.2f')} [{_f(cr['ci95'][0], '.2f')}, "
                  f"{_f(cr['ci95'][1], '.2f')}] (Wilcoxon p {_f(tc['p_value'], '.3g')}, {tc['n']} pairs); "
                  f"{'significant' if ab['significant_at_0.05'] else 'not significant'} at 0.05")
    print("targets (issue #13):")
    for key, t in s["targets"].items():
        verdict = {True: "holds", False: "FAILS", None: "not measurable"}[t["holds"]]
        shown = {k: v for k, v in t.items() if k != "holds"}
        print(f"  {key:34s} {verdict:15s} {json.dumps(shown)}")


def plot(out: dict, directory) -> list:
    """Per scene: each planner's success (bars) and the distributions of its tool-path lengths (own
    successes) and planning times (every planning), as box plots."""
    from harvest.experiments.plotting import new_figure, save_figure

    paths = []
    for scene, s in out["scenes"].items():
        names = list(s["planners"])
        fig, (a, b, c) = new_figure(12.0, 3.8, ncols=3)
        a.bar(names, [s["planners"][n]["success_rate"] * 100 for n in names], color="tab:blue")
        a.set_ylabel("success (%)")
        a.set_ylim(0, 105)
        d = s["distributions"]
        b.boxplot([d[n]["tcp_path_m"] or [np.nan] for n in names], tick_labels=names)
        b.set_ylabel("end-effector path (m), own successes")
        c.boxplot([d[n]["time_s"] for n in names], tick_labels=names)
        c.set_yscale("log")
        c.set_ylabel("planning time (s), every planning")
        for ax in (a, b, c):
            ax.tick_params(axis="x", rotation=45, labelsize=8)
        fig.suptitle(f"{scene} scene: {s['plans']} plannings per planner (seed {out['seed']})")
        paths += save_figure(fig, directory, f"planners_{scene}")
    return paths


def run(args) -> int:
    from harvest.experiments.plotting import draw_or_report
    from harvest.experiments.progress import eta_progress

    bars: dict = {}

    def progress(scene, i, n, k, kk):
        bar = bars.setdefault(scene, eta_progress(f"{scene} plannings", args.json))
        bar((i - 1) * kk + k, n * kk)

    try:
        config = BenchConfig(seed=args.seed, runs=args.runs, repeats=args.repeats, chen_repeats=args.chen_repeats,
                             timeout_s=args.timeout, planners=args.planners, scene=args.scene, map_source=args.map,
                             row_shift_m=args.row_shift, smoother=None if args.smoother == "own" else args.smoother,
                             ablation=not args.no_ablation)
    except ValueError as exc:
        print(f"harvest bench planners: {exc}", file=sys.stderr)
        return 2
    out = run_bench(config, progress=progress)
    if args.plot and draw_or_report(lambda: plot(out, args.plot), "harvest bench planners") is None:
        return 1
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"\nseed {out['seed']}, {out['map']} maps, time-out {out['timeout_s']} s, the same fast checker, edge "
          f"resolution and timers for every planner; every path re-checked densely with FCL")
    for name, s in out["scenes"].items():
        _print_scene(name, s)
    return 0


def _planner_list(text: str) -> tuple[str, ...]:
    names = tuple(s.strip() for s in text.split(",") if s.strip())
    unknown = [n for n in names if n not in PLANNERS]
    if not names or unknown:
        raise argparse.ArgumentTypeError(f"comma-separated names from {','.join(PLANNERS)}; unknown: "
                                         f"{','.join(unknown) or '(none given)'}")
    if len(set(names)) != len(names):
        raise argparse.ArgumentTypeError(f"each planner once, got {text!r}")
    return names


def register(subparsers) -> None:
    from harvest.planning.smoothing import DEFAULT_SMOOTHER, SMOOTHERS

    p = subparsers.add_parser(
        "planners", help="region-guided planner vs RRT, RRT-Connect, TSRRT, KPIECE, Bac's bi-RRT",
        description="Chen 2023 §3.2 comparison, fair to every planner: the same problems, perturbed scenes, "
                    "seeds, fast checker, time-out and timers; every path re-checked densely with FCL (time = plan "
                    "call + that check; a path succeeds only if it passes). Success and time over all plannings; "
                    "quality (end-effector path, JAIC before/after smoothing, collision checks) over the pairs every "
                    "planner solved; paired ratios to RRT-Connect with 95 % bootstrap intervals; the granularity-1 "
                    "ablation of the region-guided planner; issue #13's targets, each said to hold or fail.")
    p.add_argument("--seed", type=int, default=0, help="seed of the rows, perturbations and planners (default 0)")
    p.add_argument("--runs", type=positive_int, default=50, help="row problems (default 50, as Chen 2023)")
    p.add_argument("--repeats", type=positive_int, default=5,
                   help="plannings per row problem and planner, each on a perturbed scene with its own seed (default 5)")
    p.add_argument("--chen-repeats", type=positive_int, default=50,
                   help="plannings of the Chen Fig. 6-style scene per planner (default 50, as Chen 2023 §3.2)")
    p.add_argument("--timeout", type=positive_float, default=2.0,
                   help="time-out of every planner, s (default 2, Chen 2023 §3.1)")
    p.add_argument("--planners", type=_planner_list, default=PLANNERS,
                   help=f"comma-separated planners to compare (default all: {','.join(PLANNERS)}); paired ratios "
                        f"need rrt_connect, the ablation region_guided")
    p.add_argument("--scene", choices=("row", "chen", "both"), default="both",
                   help="sweet-pepper row problems, the Chen Fig. 6-style block scene, or both (default); the "
                        "top-level JSON keys describe the rows (the Chen scene with --scene chen)")
    p.add_argument("--map", choices=("truth", "perceived"), default="truth",
                   help="plan the rows on their true primitives (default) or on the maps the simulated camera builds "
                        "(a path then succeeds only if it is also free in the true row; such maps are not perturbed)")
    p.add_argument("--row-shift", type=non_negative_float, default=ROW_SHIFT_M,
                   help=f"radius (m) of the rows' perturbation: each stem but the target's moved horizontally with "
                        f"its wire and fruit (default {ROW_SHIFT_M}; Chen's 0.1 lets stems cross; 0 = none)")
    p.add_argument("--smoother", choices=SMOOTHERS + ("own",), default=DEFAULT_SMOOTHER,
                   help=f"one smoother for every planner (default {DEFAULT_SMOOTHER}, the stack's; 'own': each "
                        f"planner's default, e.g. Bac's divide and conquer for bi_rrt, shown in the output)")
    p.add_argument("--no-ablation", action="store_true",
                   help="skip the region-guided granularity-1 ablation (one region: unguided workspace sampling)")
    p.add_argument("--plot", metavar="DIR",
                   help="also draw each scene's success and path-length and time distributions (PNG and SVG) "
                        "into DIR")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    p.set_defaults(func=run)
