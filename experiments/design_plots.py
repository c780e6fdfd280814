"""Van Henten et al. 2009 Figs 6, 8, 9: the scene and an optimal design's arm at several configurations
along its A* path (light to dark from start to goal)."""
from __future__ import annotations

import numpy as np

from harvest.experiments.design_kinematics import fk
from harvest.experiments.plotting import new_figure, save_figure

#: Arm poses drawn along a path (start and goal included).
POSES_PER_PATH = 8


def _draw_scene(ax, scene) -> None:
    from matplotlib.patches import Rectangle

    for x0, y0, x1, y1 in scene.stems:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="green"))
    for x0, y0, x1, y1 in scene.walls:
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color="grey", alpha=0.6))
    for gx, gy in scene.goals.values():
        ax.plot(gx, gy, "kx", ms=8)
    ax.axhline(0.0, color="tan", lw=1, ls="--")
    ax.set_aspect("equal")
    ax.set_xlim(-900, 900)
    ax.set_ylim(-150, 800)
    ax.set_xlabel("x along the row (mm)")
    ax.set_ylabel("y into the crop (mm)")


def _draw_arm(ax, chain, path) -> None:
    picks = np.unique(np.linspace(0, len(path) - 1, POSES_PER_PATH).round().astype(int))
    pts, _ = fk(chain, path[picks])
    for k, p in enumerate(pts):
        shade = 0.25 + 0.75 * k / max(len(pts) - 1, 1)
        for i in range(chain.n):
            ax.plot(p[i:i + 2, 0], p[i:i + 2, 1], "-", color=(0.1, 0.2, 0.8, shade), lw=max(chain.widths[i] / 25, 1.5),
                    solid_capstyle="round")
    ax.plot(*fk(chain, path)[0][:, -1].T, ":", color="red", lw=1)


def plot_case(case: int, scene, results, directory) -> list:
    """One figure per case: Case 1 (Fig. 6) every type, Case 2 (Fig. 8) the best design per goal, Case 3
    (Fig. 9) the PRR at each goal. Returns the files written."""
    panels = []
    for r in results:
        for e in r.per_goal:
            if e.path is not None:
                panels.append((f"{r.label} → {e.goal}: P = {e.performance:.0f}", r.chain, e.path))
    if not panels:
        return []
    cols = min(4, len(panels))
    rows = int(np.ceil(len(panels) / cols))
    fig, axes = new_figure(4.0 * cols, 3.0 * rows, nrows=rows, ncols=cols, squeeze=False)
    for ax in axes.flat[len(panels):]:
        ax.axis("off")
    for ax, (title, chain, path) in zip(axes.flat, panels):
        _draw_scene(ax, scene)
        _draw_arm(ax, chain, path)
        ax.set_title(title, fontsize=8)
    name = {1: "vanhenten_fig6_case1", 2: "vanhenten_fig8_case2", 3: "vanhenten_fig9_case3"}[case]
    return save_figure(fig, directory, name)
