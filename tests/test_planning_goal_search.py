"""Bac 2015 goal search: φ_Dev (Eq. 1), robot-position rule, smallest φ_Dev among free azimuths."""
import numpy as np
import pytest

from harvest.core.header import Header
from harvest.mapping.collision_scene import CollisionScene
from harvest.mapping.types import FruitPrimitive, FruitSide, ObstacleMap
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import phi_dev
from harvest.planning.goal_search import CONSTRAINED_AZIMUTHS_DEG, FULL_AZIMUTHS_DEG, GoalSearch, choose_position
from harvest.planning.types import GoalStatus


def test_phi_dev_wraps():
    assert phi_dev(np.radians(350), np.radians(10)) == pytest.approx(np.radians(20))
    assert phi_dev(np.radians(180), np.radians(-60)) == pytest.approx(np.radians(120))
    assert phi_dev(0.0, np.radians(60)) == pytest.approx(np.radians(60))
    assert len(CONSTRAINED_AZIMUTHS_DEG) == 13 and len(FULL_AZIMUTHS_DEG) == 36


def test_position_rule_most_free_then_middle():
    pos = np.arange(8) * 0.1
    assert choose_position(np.array([0, 5, 1, 1, 1, 1, 1, 0]), pos, (0.3, 0.4)) == 1
    assert choose_position(np.array([3, 3, 3, 3, 3, 3, 3, 3]), pos, (0.3, 0.4)) == 3
    assert choose_position(np.array([4, 0, 0, 0, 2, 0, 0, 4]), pos, (0.3, 0.4)) == 0
    assert choose_position(np.array([4, 0, 0, 0, 0, 4, 0, 4]), pos, (0.3, 0.4)) == 5


def _fruit(azimuth_deg, x=0.0, y=0.6, z=0.9):
    az = np.radians(azimuth_deg)
    return FruitPrimitive(0, np.array([x, y, z]), 0.08, 0.1, az, FruitSide.FRONT, -1)


@pytest.fixture(scope="module")
def empty_search():
    arm = build_crops_arm()
    scene = CollisionScene(ObstacleMap(Header(0, "world"), b"", 0.01, (), (), ()))
    return GoalSearch(arm, scene)


def test_free_space_picks_the_azimuth_nearest_the_fruit(empty_search, rng):
    r = empty_search.search(_fruit(20.0), rng)
    assert r.goal.status is GoalStatus.FOUND
    # with nothing in the way the chosen φ_EE is the free azimuth with the smallest φ_Dev
    free_az = np.radians(np.array(CONSTRAINED_AZIMUTHS_DEG))[r.free[r.position_index]]
    assert r.goal.phi_dev == pytest.approx(np.min(phi_dev(np.radians(20.0), free_az)))
    assert r.free_counts[r.position_index] == r.free_counts.max()
    assert r.goal.q.shape == (9,)


def test_back_fruit_behind_stem_deviates(rng):
    """A stem right in front of a fruit at φ=0 blocks the preferred pose; the goal deviates or fails."""
    from harvest.mapping.types import CylinderChain
    from harvest.perception.types import Label

    arm = build_crops_arm()
    fruit = _fruit(0.0)
    stem = CylinderChain(Label.STEM, 1, np.array([[0.0, 0.5, 0.2], [0.0, 0.5, 1.6]]), 0.01)
    scene = CollisionScene(ObstacleMap(Header(0, "world"), b"", 0.01, (stem,), (), (fruit,)))
    r = GoalSearch(arm, scene).search(fruit, rng)
    assert not r.free[:, CONSTRAINED_AZIMUTHS_DEG.index(0.0)].any()
    if r.found:
        assert r.goal.phi_dev > np.radians(5)
    else:
        assert r.goal.status is GoalStatus.ALL_COLLIDE and "STEM" in r.goal.reason


def test_unreachable_fruit_has_a_reason(empty_search, rng):
    r = empty_search.search(_fruit(0.0, y=3.0, z=3.0), rng)
    assert r.goal.status is GoalStatus.OUT_OF_REACH and "out of reach" in r.goal.reason


def test_azimuths_wrap_round_only_when_they_go_all_the_way_round():
    from harvest.planning.goal_search import GoalSearchConfig

    assert GoalSearchConfig(azimuths_deg=FULL_AZIMUTHS_DEG).azimuths_circular
    assert GoalSearchConfig(azimuths_deg=tuple(float(a) for a in range(0, 360, 5))).azimuths_circular   # 72
    assert not GoalSearchConfig().azimuths_circular                                 # constrained −60..60°
    assert not GoalSearchConfig(azimuths_deg=tuple(float(a) for a in range(0, 180, 10))).azimuths_circular
    with pytest.raises(ValueError, match="azimuths_deg"):
        GoalSearchConfig(azimuths_deg=(10.0, 0.0))
