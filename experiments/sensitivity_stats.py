"""Bac 2015 §5.2.1's repeated-measures logistic regression of Suc_Goal: GEE (binomial, logit, exchangeable
correlation, clustered by fruit), Table 4's odds ratios with 95 % intervals, Bonferroni-corrected side
contrasts, QIC for the full model and for side alone, and a check for separation.

Bac fitted it in SPSS (Field 2009); statsmodels' GEE is the same estimator (robust "sandwich" standard
errors, Wald tests and intervals). Assumed where the paper is silent: Wald z tests and intervals
(β ± 1.96·SE, SPSS's default for GEE); QIC is Pan's QIC (``GEEResults.qic(scale=1)[0]``, the trace-
penalised one, SPSS's "QIC"; QICu is added beside it); Bonferroni multiplies the three side contrasts' p by 3.
Interactions, which Bac tested and dropped as not significant, are not fitted here.

Separation: when some level (e.g. front fruit, reached in every combination) or a combination of levels
predicts the outcome perfectly, the likelihood has no maximum and the coefficients involved run off to
±∞; a GEE fit then stops at huge, meaningless β. :func:`separation` finds it exactly (a linear program, as
Konis 2007); the terms involved are reported as not estimable with the direction they diverge in, and the
other terms are estimated without the perfectly predicted observations (their limit as β → ±∞).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

#: Table 4's rows, in its order: (JSON key, the factor, the level, the reference level).
TERMS = (("side_right_vs_front", "side", "right", "front"),
         ("side_left_vs_front", "side", "left", "front"),
         ("side_back_vs_front", "side", "back", "front"),
         ("stem_narrow_vs_wide", "stem", "narrow", "wide"),
         ("ee_big_vs_small", "ee", "big", "small"))
SIDE_TERMS = TERMS[:3]
#: Bac 2015 Table 4: β (SE), 95 % interval of the odds ratio (lower, OR, upper); §6.2.1: p and QIC.
PAPER_TABLE4 = {
    "constant": {"beta": 3.91, "se": 0.63, "ci95": (14.62, 169.77), "odds_ratio": 49.82, "p": "< 0.001"},
    "side_right_vs_front": {"beta": -2.31, "se": 0.71, "ci95": (0.025, 0.394), "odds_ratio": 0.099, "p": "< 0.01"},
    "side_left_vs_front": {"beta": -2.19, "se": 0.71, "ci95": (0.028, 0.450), "odds_ratio": 0.112, "p": "< 0.01"},
    "side_back_vs_front": {"beta": -3.09, "se": 0.67, "ci95": (0.012, 0.169), "odds_ratio": 0.046, "p": "< 0.001"},
    "stem_narrow_vs_wide": {"beta": -0.65, "se": 0.11, "ci95": (0.416, 0.650), "odds_ratio": 0.52, "p": "< 0.001"},
    "ee_big_vs_small": {"beta": -0.65, "se": 0.11, "ci95": (0.420, 0.645), "odds_ratio": 0.52, "p": "< 0.001"},
}
PAPER_QIC = {"full": 610.0, "side_only": 629.0}
#: Normal quantile of the two-sided 95 % interval.
Z95 = 1.959963984540054
#: Below this, a linear program's objective or a direction's component counts as zero.
LP_TOL = 1e-7


class SensitivityStatsError(ValueError):
    """Data the regression cannot use (no observations, one outcome only, a factor with one level)."""


@dataclass(frozen=True)
class Observation:
    """One fruit measured under one combination: its cluster (fruit within row), side, stem, ee, success."""

    cluster: int
    side: str       # front | right | left | back
    stem: str       # narrow | wide | recorded
    ee: str         # big | small
    success: bool


def design(obs: list[Observation], terms=TERMS) -> tuple[np.ndarray, list[str]]:
    """Treatment-coded design: the constant, then one column per term whose factor varies in ``obs``."""
    cols, names = [np.ones(len(obs))], ["constant"]
    for key, factor, level, _ in terms:
        values = [getattr(o, factor) for o in obs]
        if len(set(values)) < 2:
            continue
        cols.append(np.array([v == level for v in values], float))
        names.append(key)
    return np.stack(cols, axis=1), names


def separation(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, dict[int, str]]:
    """(observations perfectly predicted, {column involved: "+inf" | "-inf", the way its β diverges}) of the
    logit model y ~ x; both empty when the maximum-likelihood estimate exists. Repeats Konis's linear program — maximise Σ sᵢ with
    sᵢ = (2yᵢ − 1)·xᵢb ≥ 0, −1 ≤ b ≤ 1 — removing what it separates until nothing is left to separate."""
    from scipy.optimize import linprog

    sign = 2.0 * np.asarray(y, float) - 1.0
    keep = np.ones(len(y), bool)
    involved: dict[int, str] = {}
    while keep.any():
        a = sign[keep, None] * x[keep]
        res = linprog(-a.sum(axis=0), A_ub=-a, b_ub=np.zeros(len(a)), bounds=[(-1, 1)] * x.shape[1],
                      method="highs")
        if res.status != 0 or -res.fun <= LP_TOL:
            break
        s = a @ res.x
        idx = np.flatnonzero(keep)[s > LP_TOL]
        if not len(idx):
            break
        keep[idx] = False
        for j in np.flatnonzero(np.abs(res.x) > LP_TOL):
            involved.setdefault(int(j), "+inf" if res.x[j] > 0 else "-inf")
    return np.flatnonzero(~keep), dict(sorted(involved.items()))


def _fit(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> dict:
    """The GEE fit: coefficients, robust SEs, Wald p, QIC and QICu, the exchangeable correlation."""
    import statsmodels.api as sm
    from statsmodels.genmod.cov_struct import Exchangeable

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")       # convergence and domain warnings: separation is reported instead
        model = sm.GEE(y, x, groups=groups, family=sm.families.Binomial(), cov_struct=Exchangeable())
        res = model.fit(maxiter=100)
        qic, qicu = res.qic(scale=1.0)
        return {"params": np.asarray(res.params, float), "bse": np.asarray(res.bse, float),
                "p": np.asarray(res.pvalues, float), "qic": float(qic), "qicu": float(qicu),
                "correlation": float(np.ravel(res.cov_struct.dep_params)[0])}


def _score_test(x: np.ndarray, y: np.ndarray, groups: np.ndarray, j: int, row: dict) -> dict:
    """The generalized score test of β_j = 0 (Rotnitzky & Jewell 1990; statsmodels' ``compare_score_test``):
    the model without column j (its level merged with the reference) is fitted and the full model's robust
    score evaluated there. It needs no estimate of β_j, so unlike the Wald test it stays valid when separation
    sends β_j to ±∞. Not in Bac 2015 (whose fit had no separation); p Bonferroni-corrected ×3 as the Wald p."""
    import statsmodels.api as sm
    from statsmodels.genmod.cov_struct import Exchangeable

    if row.get("diverges_to") == "indeterminate":     # both levels always reached: nothing to tell apart
        return {"statistic": 0.0, "p": 1.0, "p_bonferroni": 1.0, "note": "both levels always reached"}
    cols = [k for k in range(x.shape[1]) if k != j]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        full = sm.GEE(y, x, groups=groups, family=sm.families.Binomial(), cov_struct=Exchangeable())
        sub = sm.GEE(y, x[:, cols], groups=groups, family=sm.families.Binomial(), cov_struct=Exchangeable())
        r = full.compare_score_test(sub.fit(maxiter=100))
    p = float(r["p-value"])
    return {"statistic": float(r["statistic"]), "p": p, "p_bonferroni": min(1.0, p * len(SIDE_TERMS))}


def _full_rank(x: np.ndarray, order: list[int]) -> list[int]:
    """Columns of ``x`` taken greedily in ``order`` while they add rank."""
    kept: list[int] = []
    for j in order:
        if np.linalg.matrix_rank(x[:, kept + [j]]) == len(kept) + 1:
            kept.append(j)
    return sorted(kept)


def term_row(beta: float, se: float, p: float) -> dict:
    return {"beta": beta, "se": se, "odds_ratio": float(np.exp(beta)),
            "ci95": [float(np.exp(beta - Z95 * se)), float(np.exp(beta + Z95 * se))], "p": p}


def analyse(obs: list[Observation]) -> dict:
    """Table 4 on ``obs`` (GEE clustered by ``cluster``): ``terms`` (each {beta, se, odds_ratio, ci95, p},
    None where not estimable, plus ``p_bonferroni`` on the side contrasts), ``constant``, ``qic`` {full,
    side_only} (+ ``qicu``), ``separation`` and the counts. A factor that does not vary (the stem spacing of
    recorded rows) is left out of the model and listed under ``dropped``."""
    if not obs:
        raise SensitivityStatsError("no observations to analyse")
    y = np.array([o.success for o in obs], float)
    if y.min() == y.max():
        raise SensitivityStatsError(f"every observation is a {'success' if y[0] else 'failure'}: nothing to regress")
    groups = np.array([o.cluster for o in obs])
    x, names = design(obs)
    if "side_right_vs_front" not in names and "side_back_vs_front" not in names:
        raise SensitivityStatsError("all fruit on one side: the side factor cannot be estimated")
    dropped = sorted({f for _, f, _, _ in TERMS} - {t[1] for t in TERMS if t[0] in names})
    sep_rows, sep_cols = separation(x, y)
    res = _fit(x, y, groups)
    side = _fit(x[:, [j for j, n in enumerate(names) if n.startswith("side_") or n == "constant"]], y, groups)
    estimates = {n: (float(res["params"][j]), float(res["bse"][j]), float(res["p"][j])) for j, n in enumerate(names)}
    fit_on = len(y)
    if len(sep_rows):
        # The terms not involved, estimated on the observations the separation does not predict perfectly.
        keep = np.setdiff1d(np.arange(len(y)), sep_rows)
        free_cols = [j for j in range(len(names)) if j not in sep_cols]
        estimates = {n: None for n in names}
        if len(keep) and 0 < y[keep].mean() < 1:
            cols = _full_rank(x[keep], free_cols + list(sep_cols))
            sub = _fit(x[keep][:, cols], y[keep], groups[keep])
            for k, j in enumerate(cols):
                if j in free_cols:
                    estimates[names[j]] = (float(sub["params"][k]), float(sub["bse"][k]), float(sub["p"][k]))
        fit_on = len(keep)
    terms: dict = {}
    for key, factor, level, ref in TERMS:
        if key not in names:
            continue
        e = estimates[key]
        row = term_row(*e) if e is not None else {"beta": None, "se": None, "odds_ratio": None, "ci95": None,
                                                  "p": None}
        row["level"], row["reference"] = level, ref
        if e is None:
            row["diverges_to"] = sep_cols.get(names.index(key), "±inf")
            rates = {lv: [o.success for o in obs if getattr(o, factor) == lv] for lv in (level, ref)}
            if all(r and min(r) == max(r) for r in rates.values()) and rates[level][0] == rates[ref][0]:
                # both levels always (or never) succeed: no direction, the contrast is simply undefined
                row["diverges_to"] = "indeterminate"
        terms[key] = row
    for key, *_ in SIDE_TERMS:
        if key in terms:
            p = terms[key]["p"]
            terms[key]["p_bonferroni"] = None if p is None else min(1.0, p * len(SIDE_TERMS))
            terms[key]["score_test"] = _score_test(x, y, groups, names.index(key), terms[key])
    c = estimates["constant"]
    constant = term_row(*c) if c is not None else {"beta": None, "se": None, "odds_ratio": None, "ci95": None,
                                                   "p": None, "diverges_to": sep_cols.get(0, "±inf")}
    return {
        "terms": terms, "constant": constant,
        "qic": {"full": res["qic"], "side_only": side["qic"], "qicu_full": res["qicu"],
                "qicu_side_only": side["qicu"],
                "which": "QIC (Pan 2001, trace penalty; statsmodels GEEResults.qic(scale=1)[0])"},
        "separation": {"detected": bool(len(sep_rows)), "observations": int(len(sep_rows)),
                       "terms": [names[j] for j in sep_cols], "fit_on_observations": int(fit_on),
                       "by_level": _separated_levels(obs, sep_rows)},
        "n_observations": len(obs), "n_clusters": int(len(np.unique(groups))),
        "correlation": res["correlation"],
        "dropped": dropped,
    }


def _separated_levels(obs: list[Observation], sep_rows) -> dict:
    """Per side level: how many of its observations the separation predicts, and their share of successes."""
    out: dict = {}
    for i in sep_rows:
        o = obs[int(i)]
        d = out.setdefault(o.side, {"observations": 0, "successes": 0})
        d["observations"] += 1
        d["successes"] += int(o.success)
    return out


#: The contrast that tests "back lowest" among the sides behind and beside the stem, fitted when front
#: fruit are left out: (JSON key, factor, level, reference), with the stem and end-effector terms beside it.
WITHOUT_FRONT_TERMS = (("side_back_vs_left_right", "side", "back", "left_right"),) + TERMS[3:]


def analyse_without_front(obs: list[Observation]) -> dict:
    """Back against left+right on the fruit that are not at the front, adjusted for S_Stem and D_EE (GEE as
    :func:`analyse`). Not in Bac 2015: where front fruit are reached in every combination (separation), Table
    4's side contrasts have no finite estimate, and this is the side contrast that the data can still test.
    Returns ``terms`` ({beta, se, odds_ratio, ci95, p} or not estimable with ``diverges_to``), ``separation``
    and the counts; raises :class:`SensitivityStatsError` when there is nothing to regress."""
    rest = [Observation(o.cluster, "left_right" if o.side in ("left", "right") else o.side, o.stem, o.ee, o.success)
            for o in obs if o.side != "front"]
    if not rest:
        raise SensitivityStatsError("no fruit beside or behind the stem")
    y = np.array([o.success for o in rest], float)
    if y.min() == y.max():
        raise SensitivityStatsError(f"every fruit beside or behind the stem is a {'success' if y[0] else 'failure'}")
    x, names = design(rest, WITHOUT_FRONT_TERMS)
    if "side_back_vs_left_right" not in names:
        raise SensitivityStatsError("no back fruit, or only back fruit, beside the front ones")
    groups = np.array([o.cluster for o in rest])
    sep_rows, sep_cols = separation(x, y)
    keep = np.setdiff1d(np.arange(len(y)), sep_rows)
    free = [j for j in range(len(names)) if j not in sep_cols]
    estimates: dict = dict.fromkeys(names)
    if len(keep) and 0 < y[keep].mean() < 1:
        cols = _full_rank(x[keep], free + list(sep_cols))
        fit = _fit(x[keep][:, cols], y[keep], groups[keep])
        for k, j in enumerate(cols):
            if j in free:
                estimates[names[j]] = (float(fit["params"][k]), float(fit["bse"][k]), float(fit["p"][k]))
    terms = {}
    for key, _, level, ref in WITHOUT_FRONT_TERMS:
        if key not in names:
            continue
        e = estimates[key]
        row = term_row(*e) if e is not None else {"beta": None, "se": None, "odds_ratio": None, "ci95": None,
                                                  "p": None, "diverges_to": sep_cols.get(names.index(key), "±inf")}
        row["level"], row["reference"] = level, ref
        terms[key] = row
    return {"terms": terms, "n_observations": len(rest), "n_clusters": int(len(np.unique(groups))),
            "separation": {"detected": bool(len(sep_rows)), "observations": int(len(sep_rows)),
                           "terms": [names[j] for j in sep_cols]}}
