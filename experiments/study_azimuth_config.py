"""What-if settings of `harvest study azimuth`: the generated row, the goal search, the arm and the planner.

Every default is the study as specified (Bac 2015 §4–5 where the paper gives a value, the documented
assumptions elsewhere); a YAML/TOML file given with ``--config`` changes any field, e.g.::

    row:  {fruit_z_range_m: [0.8, 1.0], fruit_stem_offset_range_m: [0.0, 0.0]}
    goal: {standoff: 0.0}
    arm:  {link_cross_sections: [0.12, 0.12, 0.11, 0.11, 0.10, 0.09, 0.09, 0.09]}
    plan: {resolutions: [0.07, 0.05, 0.03], max_iterations: 1500}

The flags stay in charge of what they name: ``--fruit`` sets ``row.n_fruit``, ``--spacing wide`` multiplies
``row.spacing_scale`` by 1.5, ``--ee small`` scales the ``arm.ee_*`` box by 0.75, and the two methods set
``goal.azimuths_deg`` (constrained: 13 angles, full: 36). ``plan`` applies with ``--plan`` only.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from harvest.planning.bi_rrt import BiRrtConfig
from harvest.planning.crops_arm import ArmConfig
from harvest.planning.goal_search import GoalSearchConfig
from harvest.sim.crop_row import CropRowConfig

#: Bac 2015 §4, Table 2: the 'wide' stem spacing is +50 %, the 'small' end effector −25 % in every dimension.
WIDE_SPACING_SCALE = 1.5
SMALL_EE_SCALE = 0.75


@dataclass(frozen=True, slots=True)
class AzimuthStudyConfig:
    """The row (sweet-pepper preset), the goal search (constrained method), the CROPS arm and, for ``--plan``,
    Bac's bi-RRT cascade (§2.3.3–2.3.4 defaults; its ``final_check_resolution`` is the step of the dense FCL
    check every path must pass, the pipeline's by default)."""

    row: CropRowConfig = field(default_factory=CropRowConfig.sweet_pepper)
    goal: GoalSearchConfig = field(default_factory=GoalSearchConfig)
    arm: ArmConfig = field(default_factory=ArmConfig)
    plan: BiRrtConfig = field(default_factory=BiRrtConfig)
