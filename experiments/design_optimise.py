"""Van Henten et al. 2009's manipulator design optimisation: DIRECT (Jones et al. 1993, the paper's §2.3;
``scipy.optimize.direct`` in its original, not locally biased, form) over the link parameters and base
position, each design's criterion Eq. 9 from an A* path (Eq. 2) and the goal dexterity (Eq. 8).

Cases (§3.1–3.3): 1 — seven three-link types, base fixed in front of the cucumber, picking angle 135°;
2 — PPR, PRR, PRP per goal, first joint a prismatic one along the path (its twist fixed at 0), base x and
picking angle optimised; 3 — one PRR for all four goals (criterion summed), picking angles fixed at
Table 4's. A design that cannot reach its goal, whose start or every goal configuration collides, or that
has no collision-free path costs ``no_path_penalty`` per goal (the paper: "heavily penalised", §2.2.1; the
value 10 000, two orders above every table entry, is our choice).

Departures: R link lengths are bounded to 50–600 mm like the prismatic travel (the paper gives bounds for
rotations, travel and twist only); Case 2's base is bounded to −600…0 mm (Table 4's bases are all
negative, one at −599); the picking angle of Case 2 to 0–180° (approach from the path's side of the row).
Nothing here is random: DIRECT is deterministic, so serial, ``--workers`` and ``--dask`` give identical
results without seeds.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from scipy.optimize import direct

from harvest.experiments.design_astar import GridConfig, build_grid, collision_grid, search
from harvest.experiments.design_criterion import (
    CASE1_CRITERION,
    CASE2_CRITERION,
    CriterionConfig,
    dexterity,
    dexterity_term,
)
from harvest.experiments.design_kinematics import Chain, collides, ik, start_configuration
from harvest.experiments.design_scene import CASE1_BASE_MM, PATH_Y_MM, Scene, case1_scene, case2_scene

#: Van Henten 2009 Tables 1, 3, 4 and §3.3.3. Table 1's RRP lists "d3 = 50 mm" for its prismatic link
#: (the travel it never uses, §3.1.3); the link's twist is not given, so that design is not re-evaluated.
PAPER: dict = {
    "table1": {
        "RRR": {"parameters": {"d1": 380, "d2": 251, "d3": 95}, "performance": 133},
        "RRP": {"parameters": {"d1": 411, "d2": 103, "d3": 50}, "performance": 86},
        "RPR": {"parameters": {"d1": 367, "alpha2": 60, "d3": 325}, "performance": 135},
        "RPP": {"parameters": {"d1": 399, "alpha2": -3, "alpha3": 52}, "performance": 153},
        "PRR": {"parameters": {"alpha1": 80, "d2": 350, "d3": 331}, "performance": 135},
        "PRP": {"parameters": {"alpha1": 89, "d2": 400, "alpha3": 51}, "performance": 152},
        "PPR": {"parameters": {"alpha1": 80, "alpha2": -40, "d3": 368}, "performance": 433},
    },
    "table3": {"PPR": {"behind": 204, "left": 168, "right": 158, "in_front": 130},
               "PRR": {"behind": 183, "left": 84, "right": 62, "in_front": 40},
               "PRP": {"behind": 225, "left": 106, "right": 80, "in_front": 67}},
    "table4": {"behind": {"base": -367, "d2": 450, "d3": 258, "picking_angle": 130},
               "left": {"base": -200, "d2": 317, "d3": 175, "picking_angle": 70},
               "right": {"base": -529, "d2": 492, "d3": 204, "picking_angle": 46},
               "in_front": {"base": -599, "d2": 396, "d3": 300, "picking_angle": 34}},
    "case3": {"base": -519, "d2": 499, "d3": 223},
    "evaluations_case1": {"min": 201, "max": 325, "mean": 256},     # §3.1.3
    "best_case1": "RRP", "worst_case1": "PPR", "best_case2": "PRR",
}
CASE1_TYPES = ("RRR", "RRP", "RPR", "RPP", "PRR", "PRP", "PPR")    # §3.1.2
CASE2_TYPES = ("PPR", "PRR", "PRP")                                # §3.2.2
GOALS = ("behind", "left", "right", "in_front")                   # §3.2.1, Table 3's order
#: §3.2.2: link widths 110, 90, 70 mm (from the Eshed MK2, Table 2).
REALISTIC_WIDTHS_MM = (110.0, 90.0, 70.0)
#: ASSUMED: Case 1's links are thin (Case 2 is where "realistic values were used for the width", §3.2.2,
#: because in Case 1 the arm "skimmed along the surface of obstacles", §3.1.3): 20 mm, about a line in Fig. 6.
CASE1_WIDTH_MM = 20.0
#: ASSUMED: travel of Case 2/3's first prismatic joint, the cart along the path, from the base (the robot's
#: initial position, §3.2.3). The 50–600 mm of §3.1.2 are a telescopic link's; Table 4's own designs need
#: more: its 'in front' PRR (base −599) reaches the goal only with the cart ~700 mm on, and Case 3's robot
#: (base −519) reaches 'left' only ~780 mm on.
CART_TRAVEL_MM = (0.0, 1200.0)
#: Our choice for "heavily penalised" (§2.2.1), per goal.
NO_PATH_PENALTY = 10_000.0


class DesignError(ValueError):
    """A design request that cannot be run: unknown case, link type or goal, or a bad budget."""


@dataclass(frozen=True)
class CaseConfig:
    """One case of §3: what is optimised, in which scene, with which criterion and DIRECT budget."""

    case: int
    types: tuple[str, ...]
    goals: tuple[str, ...]
    criterion: CriterionConfig
    widths_mm: tuple[float, float, float]
    max_evaluations: int
    grid: GridConfig = field(default_factory=GridConfig)
    link_length_bounds_mm: tuple[float, float] = (50.0, 600.0)    # ASSUMED (module docstring)
    twist_bounds_deg: tuple[float, float] = (-90.0, 90.0)         # §3.1.2
    base_bounds_mm: tuple[float, float] = (-600.0, 0.0)           # ASSUMED (module docstring)
    picking_angle_deg: float = 135.0                              # §3.1.2 (Case 1 only)
    picking_angle_bounds_deg: tuple[float, float] = (0.0, 180.0)  # ASSUMED (Case 2)
    no_path_penalty: float = NO_PATH_PENALTY
    locally_biased: bool = False                                  # original DIRECT (Jones et al. 1993)

    def scene(self) -> Scene:
        return case1_scene() if self.case == 1 else case2_scene()


#: Case 1: §3.1; budget 325 = the most evaluations the paper's DIRECT used (§3.1.3).
CASE1 = CaseConfig(1, CASE1_TYPES, ("behind",), CASE1_CRITERION, (CASE1_WIDTH_MM,) * 3, 325)
#: Case 2: §3.2. ASSUMED budget: Case 1's 325 (the paper gives no count for Case 2; twelve designs must fit
#: the 10-minute target on two cores).
CASE2 = CaseConfig(2, CASE2_TYPES, GOALS, CASE2_CRITERION, REALISTIC_WIDTHS_MM, 325)
#: Case 3: §3.3, one PRR, three parameters; budget as Case 1's (each evaluation is four searches).
CASE3 = CaseConfig(3, ("PRR",), GOALS, CASE2_CRITERION, REALISTIC_WIDTHS_MM, 325)
CASES = {1: CASE1, 2: CASE2, 3: CASE3}


@dataclass(frozen=True)
class GoalEvaluation:
    """Eq. 9 for one goal: performance, Eq. 2 length, Eq. 8 dexterity, the A* path (None: penalised)."""

    goal: str
    performance: float
    path_length: float
    dexterity: float
    path: np.ndarray | None
    reason: str = ""


@dataclass(frozen=True)
class DesignTask:
    """One task for ``Runner.map``: optimise ``types`` (for ``goal``, or all of the case's goals), or with
    ``fixed`` evaluate the given parameter vector once. ``seed`` is carried for the runner's contract;
    nothing in a task is random."""

    config: CaseConfig
    types: str
    goal: str
    fixed: tuple[float, ...] | None = None
    label: str = ""
    chain: Chain | None = None          # an explicit chain to evaluate (the project's arm)
    seed: int = 0


@dataclass(frozen=True)
class DesignResult:
    """One optimised (or evaluated) design."""

    label: str
    types: str
    goal: str
    performance: float
    path_length: float
    dexterity: float
    parameters: dict
    evaluations: int
    per_goal: tuple[GoalEvaluation, ...]
    chain: Chain
    paper_performance: float | None = None
    paper_design_ours: float | None = None


def parameter_names(config: CaseConfig, types: str) -> list[str]:
    """Names of the DIRECT variables: d_i (R length) / alpha_i (P twist) per optimised link, plus the base
    and picking angle in Case 2, the base in Case 3."""
    links = [("d" if t == "R" else "alpha") + str(i + 1) for i, t in enumerate(types)]
    if config.case == 1:
        return links
    if config.case == 2:
        return ["base"] + links[1:] + ["picking_angle"]
    return ["base"] + links[1:]


def bounds(config: CaseConfig, types: str) -> list[tuple[float, float]]:
    out = []
    for name in parameter_names(config, types):
        if name == "base":
            out.append(config.base_bounds_mm)
        elif name == "picking_angle":
            out.append(config.picking_angle_bounds_deg)
        elif name.startswith("d"):
            out.append(config.link_length_bounds_mm)
        else:
            out.append(config.twist_bounds_deg)
    return out


def make_chain(config: CaseConfig, types: str, p) -> tuple[Chain, dict[str, float]]:
    """The chain and the picking angle per goal that parameter vector ``p`` stands for."""
    names = parameter_names(config, types)
    v = dict(zip(names, (float(x) for x in p)))
    if config.case == 1:
        chain = Chain(types, tuple(v[n] for n in names), config.widths_mm, CASE1_BASE_MM)
        return chain, {g: config.picking_angle_deg for g in config.goals}
    params = (0.0,) + tuple(v[n] for n in names if n not in ("base", "picking_angle"))
    chain = _cart_chain(Chain(types, params, config.widths_mm, (v["base"], PATH_Y_MM)))
    if config.case == 2:
        return chain, {g: v["picking_angle"] for g in config.goals}
    return chain, {g: float(PAPER["table4"][g]["picking_angle"]) for g in config.goals}


def _cart_chain(chain: Chain) -> Chain:
    """``chain`` with its first joint's travel the cart's (:data:`CART_TRAVEL_MM`)."""
    lower, upper = list(chain.lower), list(chain.upper)
    lower[0], upper[0] = CART_TRAVEL_MM
    return replace(chain, lower=tuple(lower), upper=tuple(upper))


def evaluate_goal(chain: Chain, scene: Scene, goal: str, angle: float, config: CaseConfig) -> GoalEvaluation:
    """Eq. 9 of ``chain`` moving from its stretched start to ``goal`` at picking angle ``angle``."""
    pen = config.no_path_penalty
    sols = ik(chain, scene.goals[goal], angle)
    if len(sols) == 0:
        return GoalEvaluation(goal, pen, float("inf"), 0.0, None, "goal out of reach")
    sols = sols[~collides(chain, sols, scene.obstacles)]
    if len(sols) == 0:
        return GoalEvaluation(goal, pen, float("inf"), 0.0, None, "every goal configuration collides")
    start = start_configuration(chain)
    if collides(chain, start[None], scene.obstacles)[0]:
        return GoalEvaluation(goal, pen, float("inf"), 0.0, None, "start configuration collides")
    dex = dexterity(chain, sols, config.criterion)
    term = np.minimum(dexterity_term(dex, config.criterion), pen)
    grid = build_grid(chain, start, config.grid)
    free = ~collision_grid(chain, grid, scene.obstacles)
    res = search(grid, free, start, sols, term, config.criterion.weights(chain))
    if res.path is None:
        return GoalEvaluation(goal, pen, float("inf"), 0.0, None, "no collision-free path")
    perf = min(res.path_length + term[res.goal_index], pen)
    return GoalEvaluation(goal, float(perf), res.path_length, float(dex[res.goal_index]), res.path)


def evaluate(config: CaseConfig, chain: Chain, angles: dict[str, float], goals) -> tuple[GoalEvaluation, ...]:
    scene = config.scene()
    return tuple(evaluate_goal(chain, scene, g, angles[g], config) for g in goals)


def run_task(task: DesignTask) -> DesignResult:
    """Optimise (DIRECT) or evaluate one design; the function ``Runner.map`` runs."""
    cfg = task.config
    goals = cfg.goals if task.goal == "all" else (task.goal,)
    names = parameter_names(cfg, task.types)
    if task.chain is not None:
        angles = {g: (cfg.picking_angle_deg if cfg.case == 1 else float(PAPER["table4"][g]["picking_angle"]))
                  for g in goals}
        per = evaluate(cfg, task.chain, angles, goals)
        return _result(task, task.chain, {}, 0, per)
    if task.fixed is not None:
        best, nfev = np.asarray(task.fixed, float), 1
    else:
        def objective(p):
            chain, angles = make_chain(cfg, task.types, p)
            return sum(e.performance for e in evaluate(cfg, chain, angles, goals))

        res = direct(objective, bounds(cfg, task.types), maxfun=cfg.max_evaluations,
                     maxiter=100 * cfg.max_evaluations, locally_biased=cfg.locally_biased)
        best, nfev = res.x, int(res.nfev)
    chain, angles = make_chain(cfg, task.types, best)
    per = evaluate(cfg, chain, angles, goals)
    params = {n: round(float(v), 2) for n, v in zip(names, best)}
    result = _result(task, chain, params, nfev, per)
    if task.fixed is None:
        result = replace(result, paper_performance=_paper_value(cfg, task.types, task.goal),
                         paper_design_ours=_paper_design_ours(cfg, task.types, task.goal))
    return result


def _result(task: DesignTask, chain: Chain, params: dict, nfev: int, per) -> DesignResult:
    perf = sum(e.performance for e in per)
    length = sum(e.path_length for e in per)
    dex = float(np.mean([e.dexterity for e in per]))
    return DesignResult(task.label or task.types, task.types, task.goal, float(perf), float(length), dex, params,
                        nfev, tuple(per), chain)


def _paper_value(cfg: CaseConfig, types: str, goal: str) -> float | None:
    if cfg.case == 1:
        return float(PAPER["table1"][types]["performance"])
    if cfg.case == 2:
        return float(PAPER["table3"][types][goal])
    return None


def paper_vector(cfg: CaseConfig, types: str, goal: str) -> tuple[float, ...] | None:
    """The paper's optimum as our parameter vector, where the paper gives all of it."""
    if cfg.case == 1:
        if types == "RRP":
            return None
        p = PAPER["table1"][types]["parameters"]
        return tuple(float(p[n]) for n in parameter_names(cfg, types))
    if cfg.case == 2:
        if types != "PRR":
            return None
        t = PAPER["table4"][goal]
        return (t["base"], t["d2"], t["d3"], t["picking_angle"])
    c = PAPER["case3"]
    return (c["base"], c["d2"], c["d3"])


def _paper_design_ours(cfg: CaseConfig, types: str, goal: str) -> float | None:
    """Eq. 9 of the paper's own optimal design in our scene (how far the scenes differ)."""
    p = paper_vector(cfg, types, goal)
    if p is None:
        return None
    goals = cfg.goals if goal == "all" else (goal,)
    chain, angles = make_chain(cfg, types, p)
    return float(sum(e.performance for e in evaluate(cfg, chain, angles, goals)))


def project_pprr_chain(cfg: CaseConfig) -> Chain:
    """The project's PPRR arm (``planning/robots.py``) in the horizontal slice: its vertical lift drops out
    (it moves along the slice's normal), leaving cart (P along the path, twist 0, its ±1 m travel), shoulder
    and elbow (R, ±360°) with the links of its config and its widths. The cart starts where the paper's
    Case 3 robot starts (−519 mm) in Cases 2/3, in front of the cucumber (0) in Case 1; the arm stretched."""
    from harvest.planning.robots import PprrConfig

    pc = PprrConfig()
    cart = tuple(1000.0 * x for x in pc.cart_range_m)
    rot = float(np.degrees(pc.rotation_limit_rad))
    widths = tuple(1000.0 * w for w in pc.widths_m) if cfg.case != 1 else cfg.widths_mm
    start_x = CASE1_BASE_MM[0] if cfg.case == 1 else float(PAPER["case3"]["base"])
    return Chain("PRR", (0.0, 1000.0 * pc.link2_length_m, 1000.0 * pc.link3_length_m), widths, (0.0, PATH_Y_MM),
                 (cart[0], -rot, -rot), (cart[1], rot, rot), (start_x, 0.0, 0.0))


def paper_pprr_chain(cfg: CaseConfig) -> Chain:
    """The paper's recommended PPRR (§4.1) in the slice: Case 3's PRR (base −519, links 499 and 223 mm)
    with the vertical prismatic link dropped; in Case 1 at Case 1's fixed base."""
    c = PAPER["case3"]
    if cfg.case == 1:
        return Chain("PRR", (0.0, float(c["d2"]), float(c["d3"])), cfg.widths_mm, CASE1_BASE_MM)
    return _cart_chain(Chain("PRR", (0.0, float(c["d2"]), float(c["d3"])), cfg.widths_mm,
                             (float(c["base"]), PATH_Y_MM)))


def build_tasks(cfg: CaseConfig, types: tuple[str, ...] | None = None, goals: tuple[str, ...] | None = None,
                pprr: bool = True) -> list[DesignTask]:
    """Tasks of a case: a design per type (Case 1), per type and goal (Case 2), one for all goals (Case 3),
    then the two PPRR evaluations."""
    types = types or cfg.types
    bad = [t for t in types if t not in cfg.types]
    if bad:
        raise DesignError(f"case {cfg.case}: link type(s) {', '.join(bad)} not in the case: {', '.join(cfg.types)}")
    goals = goals or cfg.goals
    badg = [g for g in goals if g not in cfg.goals]
    if badg:
        raise DesignError(f"case {cfg.case}: goal(s) {', '.join(badg)} not in the case: {', '.join(cfg.goals)}")
    if cfg.case == 3 and tuple(goals) != cfg.goals:
        raise DesignError("case 3 optimises one PRR for all four goals; --goal does not apply")
    if cfg.case == 1:
        tasks = [DesignTask(cfg, t, cfg.goals[0], seed=i) for i, t in enumerate(types)]
    elif cfg.case == 2:
        tasks = [DesignTask(cfg, t, g, seed=i) for i, (g, t) in enumerate((g, t) for g in goals for t in types)]
    else:
        tasks = [DesignTask(cfg, "PRR", "all")]
    if pprr:
        goal = cfg.goals[0] if cfg.case == 1 else "all"
        tasks.append(DesignTask(cfg, "PRR", goal, label="paper PPRR", chain=paper_pprr_chain(cfg)))
        tasks.append(DesignTask(cfg, "PRR", goal, label="project PPRR", chain=project_pprr_chain(cfg)))
    return tasks


def with_budget(cfg: CaseConfig, evaluations: int | None = None, grid: GridConfig | None = None) -> CaseConfig:
    """``cfg`` with another DIRECT budget and/or grid (tests, quick looks)."""
    if evaluations is not None and evaluations < 1:
        raise DesignError(f"--budget must be >= 1 evaluation, got {evaluations}")
    return replace(cfg, max_evaluations=evaluations or cfg.max_evaluations, grid=grid or cfg.grid)
