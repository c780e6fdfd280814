"""The horizontal-slice cucumber scenes of Van Henten et al. 2009: Fig. 5 (Case 1) and Fig. 7 (Cases 2, 3).

Frame (top view, mm): x along the row (the robot's path), y from the path into the crop; the path is the
line y = 0. The figures are missing from the text; every dimension the text does not give is a named
constant below marked ASSUMED with its reason. Obstacles are axis-aligned boxes ``(x0, y0, x1, y1)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: §3.1.1: "The distance between the cucumber stems is 350 mm".
STEM_SPACING_MM = 350.0
#: Centre of the target stem. The four goals of §3.2.1 surround (0, 450) symmetrically ('left' (−100, 450),
#: 'right' (100, 450), 'in front' (0, 350), 'behind' (0, 550)), so the stem stands at (0, 450) and the
#: path at y = 0 (the goals' coordinates are measured from the path).
TARGET_STEM_XY_MM = (0.0, 450.0)
#: ASSUMED: stems drawn as squares of 20 mm (a cucumber stem is 10–20 mm thick). It must be small: the
#: paper's optimal 'behind' PRR (Table 4: picking angle 130°, 70 mm third link) passes 64 mm from the
#: stem centre, so with a 35 mm half-width the enlarged stem (below) can be at most about 40 mm wide.
STEM_SIDE_MM = 20.0
#: ASSUMED: how many stems either side of the target stem are modelled (the arm's reach, ≤ 1.2 m, never
#: gets past the third).
STEMS_EACH_SIDE = 3
#: ASSUMED: Case 2's target stem "was modelled larger than its real size" (§3.2.1); we double it to 40 mm,
#: the most the paper's own Table 4 'behind' design tolerates (see STEM_SIDE_MM).
ENLARGED_STEM_SIDE_MM = 40.0
#: ASSUMED: Case 2's "virtual walls were placed around this stem to force the manipulator away from the
#: other obstacles" (§3.2.1). We put one wall on either side of the target stem, halfway to its neighbours
#: (x = ±175 mm), running from the stem row (y = 450 mm; lower, Table 4's 'behind' design, whose elbow sits
#: at (166, 352) and whose third link leaves at 130°, would hit the wall's end) to y = 700 mm, 10 mm thick. They keep the arm out of the
#: neighbouring stems' half-gaps where the cucumbers of the neighbours would hang.
WALL_X_MM = 175.0
WALL_Y_RANGE_MM = (450.0, 700.0)
WALL_THICKNESS_MM = 10.0
#: §3.2.1: the four goal positions of Cases 2 and 3.
CASE2_GOALS_MM: dict[str, tuple[float, float]] = {
    "behind": (0.0, 550.0), "left": (-100.0, 450.0), "right": (100.0, 450.0), "in_front": (0.0, 350.0)}
#: ASSUMED: Case 1's cucumber hangs "behind the stem" as seen from the base (§3.1.1): the 'behind' position
#: of Case 2, (0, 550).
CASE1_CUCUMBER_MM = (0.0, 550.0)
#: §3.1.1: the Case 1 base "is considered to be fixed exactly in front of the position of the cucumber
#: fruit", on the path.
CASE1_BASE_MM = (0.0, 0.0)
#: Cases 2, 3: the base moves along the path; its x is optimised, its y is the path's.
PATH_Y_MM = 0.0
#: ASSUMED: the start configuration "stretched ... in the path parallel to the plants" (§3.1.1) points
#: along +x, i.e. towards the target for the negative base positions of Table 4 (see
#: ``design_kinematics.start_configuration``).
START_HEADING_DEG = 0.0


@dataclass(frozen=True)
class Scene:
    """One horizontal slice: obstacle boxes (k, 4) ``x0, y0, x1, y1`` mm, named goals, what to draw."""

    name: str
    obstacles: np.ndarray
    goals: dict
    stems: np.ndarray          # (s, 4) boxes of the stems (for drawing; also in ``obstacles``)
    walls: np.ndarray          # (w, 4) boxes of the virtual walls (Case 2/3; empty in Case 1)


def _square(cx: float, cy: float, side: float) -> tuple[float, float, float, float]:
    h = side / 2
    return (cx - h, cy - h, cx + h, cy + h)


def _stems(target_side: float) -> np.ndarray:
    cx, cy = TARGET_STEM_XY_MM
    boxes = [_square(cx + k * STEM_SPACING_MM, cy, target_side if k == 0 else STEM_SIDE_MM)
             for k in range(-STEMS_EACH_SIDE, STEMS_EACH_SIDE + 1)]
    return np.array(boxes, float)


def case1_scene() -> Scene:
    """Fig. 5: a row of 20 mm stems 350 mm apart and the cucumber behind the stem in front of the base."""
    stems = _stems(STEM_SIDE_MM)
    return Scene("case1", stems, {"behind": CASE1_CUCUMBER_MM}, stems, np.zeros((0, 4)))


def case2_scene() -> Scene:
    """Fig. 7: as Fig. 5 with the target stem enlarged, virtual walls beside it and four goal positions."""
    stems = _stems(ENLARGED_STEM_SIDE_MM)
    t = WALL_THICKNESS_MM / 2
    y0, y1 = WALL_Y_RANGE_MM
    walls = np.array([(-WALL_X_MM - t, y0, -WALL_X_MM + t, y1), (WALL_X_MM - t, y0, WALL_X_MM + t, y1)], float)
    return Scene("case2", np.vstack([stems, walls]), dict(CASE2_GOALS_MM), stems, walls)
