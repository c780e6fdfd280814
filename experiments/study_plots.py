"""Figures of the azimuth and sensitivity studies (``--plot DIR``): Suc_Goal by side (Bac 2015 Fig. 10), by
robot position (Fig. 11), φ_Dev by side (Fig. 12's histograms and its means per position) and Table 4's odds
ratios with their intervals; each as PNG and SVG."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from harvest.experiments.plotting import new_figure, save_figure

GROUP_LABELS = {"all": "all fruit", "front": "front", "left_right": "left + right", "back": "back"}


def suc_goal_bars(series: dict, directory, name: str, title: str, paper: dict | None = None) -> list[Path]:
    """Grouped bars: per side group one bar per series (method or combination); the paper's as black ticks."""
    groups = [g for g in GROUP_LABELS if any(g in v for v in series.values())]
    fig, ax = new_figure(7.0, 3.8)
    width = 0.8 / max(1, len(series))
    x = np.arange(len(groups))
    for k, (label, v) in enumerate(series.items()):
        ax.bar(x + (k - (len(series) - 1) / 2) * width, [100 * v.get(g, np.nan) for g in groups], width, label=label)
    for k, (label, v) in enumerate((paper or {}).items()):
        xs = [x[i] for i, g in enumerate(groups) if g in v]
        ax.scatter(xs, [100 * v[g] for g in groups if g in v], marker="_", s=400, c="k",
                   label=f"paper ({label})" if k == 0 else None, zorder=3)
    ax.set_xticks(x, [GROUP_LABELS[g] for g in groups])
    ax.set_ylabel("Suc_Goal (%)")
    ax.set_ylim(0, 105)
    ax.set_title(title)
    ax.legend(fontsize=7)
    return save_figure(fig, directory, name)


def fig10(suc_goal: dict, directory, paper: dict | None = None) -> list[Path]:
    """Bac 2015 Fig. 10's layout: four panels (all, front, left + right, back), D_EE on x, a line per S_Stem."""
    fig, axes = new_figure(7.0, 5.5, nrows=2, ncols=2, sharey=True)
    stems = sorted({k.split("/")[0] for k in suc_goal}, reverse=True)
    ees = ("big", "small")
    for ax, g in zip(axes.ravel(), GROUP_LABELS):
        for stem, marker in zip(stems, ("D", "s", "o")):
            ys = [100 * suc_goal.get(f"{stem}/{e}", {}).get(g, np.nan) for e in ees]
            ax.plot(ees, ys, marker=marker, label=f"S_Stem {stem}")
            pys = [100 * (paper or {}).get(f"{stem}/{e}", {}).get(g, np.nan) for e in ees]
            if np.isfinite(pys).any():
                ax.plot(ees, pys, marker=marker, ls=":", c="k", label=f"paper, {stem}")
        ax.set_title(GROUP_LABELS[g])
        ax.set_xlabel("D_EE")
        ax.set_ylim(0, 105)
    axes[0, 0].set_ylabel("Suc_Goal (%)")
    axes[1, 0].set_ylabel("Suc_Goal (%)")
    axes[0, 0].legend(fontsize=7)
    return save_figure(fig, directory, "fig10_suc_goal_by_side")


def fig11(by_position: dict, directory, name: str = "fig11_suc_goal_by_position") -> list[Path]:
    """Bac 2015 Fig. 11: Suc_Goal at each single robot position, a line per series."""
    fig, ax = new_figure(6.0, 3.8)
    for (label, v), marker in zip(by_position.items(), "Dsx^ov"):
        ax.plot([float(p) for p in v], [100 * y for y in v.values()], marker=marker, label=label)
    ax.set_xlabel("P_Robot (m)")
    ax.set_ylabel("Suc_Goal (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7)
    return save_figure(fig, directory, name)


def phi_dev_histograms(devs: dict, directory, name: str = "fig12_phi_dev_histograms") -> list[Path]:
    """φ_Dev of the goals found, a histogram per side group (front, left + right, back), a series each."""
    fig, axes = new_figure(9.0, 3.2, ncols=3, sharey=True)
    bins = np.arange(0, 190, 10)
    for ax, g in zip(axes, ("front", "left_right", "back")):
        for label, v in devs.items():
            ax.hist(v.get(g, []), bins=bins, histtype="step", lw=1.5, label=label)
        ax.set_title(GROUP_LABELS[g])
        ax.set_xlabel("φ_Dev (deg)")
    axes[0].set_ylabel("fruit")
    axes[0].legend(fontsize=7)
    return save_figure(fig, directory, name)


def fig12(dev_by_position: dict, directory) -> list[Path]:
    """Bac 2015 Fig. 12: mean φ_Dev at each robot position, a panel per side group, a line per combination."""
    fig, axes = new_figure(9.0, 3.2, ncols=3, sharey=True)
    for ax, g in zip(axes, ("front", "left_right", "back")):
        for (label, v), marker in zip(dev_by_position.items(), "Dsx^"):
            pts = v[g]
            ax.plot([float(p) for p in pts], [np.nan if y is None else y for y in pts.values()], marker=marker,
                    label=label)
        ax.set_title(GROUP_LABELS[g])
        ax.set_xlabel("P_Robot (m)")
    axes[0].set_ylabel("mean φ_Dev (deg)")
    axes[0].legend(fontsize=7)
    return save_figure(fig, directory, "fig12_phi_dev_by_position")


def odds_ratios(terms: dict, paper: dict, directory) -> list[Path]:
    """Table 4's odds ratios with 95 % intervals, ours and the paper's, on a log axis; a term without a
    finite estimate (separation) is marked at the axis edge with its direction."""
    fig, ax = new_figure(6.4, 3.6)
    keys = list(terms)
    y = np.arange(len(keys))
    labelled = False
    for k, key in enumerate(keys):
        t, pp = terms[key], paper.get(key)
        if t["odds_ratio"] is not None:
            lo, hi = t["ci95"]
            ax.errorbar(t["odds_ratio"], k + 0.12, xerr=[[t["odds_ratio"] - lo], [hi - t["odds_ratio"]]], fmt="o",
                        c="C0", label="ours" if not labelled else None)
            labelled = True
        else:
            way = {"-inf": "OR → 0", "+inf": "OR → ∞"}.get(t.get("diverges_to"),
                                                          "OR undefined (both levels always reached)")
            ax.annotate(f"ours: {way} (separation)",
                        (0.02, k + 0.12), xycoords=("axes fraction", "data"), fontsize=7, color="C0")
        if pp:
            lo, hi = pp["ci95"]
            ax.errorbar(pp["odds_ratio"], k - 0.12, xerr=[[pp["odds_ratio"] - lo], [hi - pp["odds_ratio"]]],
                        fmt="s", c="k", label="paper" if k == 0 else None)
    ax.axvline(1.0, c="0.6", lw=0.8)
    ax.set_xscale("log")
    ax.set_yticks(y, [k.replace("_", " ") for k in keys])
    ax.set_xlabel("odds ratio (95 % interval)")
    ax.legend(fontsize=7)
    return save_figure(fig, directory, "table4_odds_ratios")


def azimuth_plots(r: dict, directory) -> list[Path]:
    """`harvest study azimuth --plot`: Suc_Goal by side and method, by position, φ_Dev histograms by side."""
    from harvest.experiments.study_azimuth import PAPER

    methods = ("constrained", "full")
    series = {m: {"all": r[m]["suc_goal"], **r[m]["by_side"]} for m in methods}
    paper = {"constrained": {"all": PAPER["constrained"]["suc_goal"], **PAPER["constrained"]["by_side"]}}
    out = suc_goal_bars(series, directory, "fig10_suc_goal_by_side_and_method",
                        f"Suc_Goal by side and method ({r['spacing']} spacing, {r['ee']} end effector)", paper)
    out += fig11({m: r[m]["by_position"] for m in methods}, directory)
    devs = {}
    for m in methods:
        pf = r[m]["per_fruit"]
        groups = {"front": "front", "back": "back", "left": "left_right", "right": "left_right"}
        devs[m] = {g: [d for s, d in zip(pf["side"], pf["phi_dev_deg"]) if d is not None and groups.get(s) == g]
                   for g in ("front", "left_right", "back")}
    out += phi_dev_histograms(devs, directory)
    return out


def sensitivity_plots(r: dict, directory) -> list[Path]:
    """`harvest study sensitivity --plot`: Figs 10, 11, 12 (means per position and histograms), Table 4."""
    from harvest.experiments.study_sensitivity import PAPER

    out = fig10(r["suc_goal"], directory, PAPER["suc_goal"])
    out += fig11(r["by_position"], directory)
    out += fig12({k: v["by_position_mean_deg"] for k, v in r["phi_dev"].items()}, directory)
    out += phi_dev_histograms({k: v["per_fruit_deg"] for k, v in r["phi_dev"].items()}, directory)
    if "error" not in r["gee"]:
        out += odds_ratios(r["gee"]["terms"], PAPER["table4"], directory)
    return out
