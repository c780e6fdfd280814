"""Path smoothing (planning/smoothing.py): Bac 2015 §2.3.4's divide and conquer with a reused memory, the
shortcut and partial-shortcut smoothers, and the counting checker, on a 2-D box world with known truth."""
import numpy as np
import pytest

from harvest.planning.collision import CollisionChecker, CollisionReport, SelfContact, interpolate_segment
from harvest.planning.counting_checker import CountingChecker, batches_natively, check_count, counted
from harvest.planning.path_metrics import jaic, path_length
from harvest.planning.smoothing import (
    DEFAULT_SMOOTHER,
    SMOOTHERS,
    SegmentMemory,
    divide_and_conquer,
    divide_and_conquer_fixpoint,
    partial_shortcut,
    path_free_batched,
    segment_free_batched,
    smooth_path,
    via_shortcut,
)

RES = 0.01
BOX_LO, BOX_HI = np.array([0.4, -1.0]), np.array([0.6, 0.5])   # blocks the straight line (0, 0) → (1, 0)


class BoxWorld(CollisionChecker):
    """2-D configurations; one axis-aligned box obstacle. Records every segment it is asked to check."""

    rail_position = 0.0

    def __init__(self, lo=BOX_LO, hi=BOX_HI):
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        self.n_checks = 0
        self.segments: list[tuple[tuple[float, ...], tuple[float, ...]]] = []

    def _free(self, qs: np.ndarray) -> np.ndarray:
        return ~np.all((qs >= self.lo) & (qs <= self.hi), axis=-1)

    def is_free(self, q):
        self.n_checks += 1
        return bool(self._free(np.asarray(q, float)))

    def check(self, q):
        free = self.is_free(q)
        return CollisionReport(np.asarray(q, float), (), () if free else (SelfContact("box", "q"),))

    def segment_free(self, q_a, q_b, resolution=0.01):
        self.segments.append((tuple(q_a), tuple(q_b)))
        return super().segment_free(q_a, q_b, resolution)


class BatchedBoxWorld(BoxWorld):
    """The same world with a native batch check (the fast checker's kind)."""

    def check_batch(self, qs):
        qs = np.atleast_2d(np.asarray(qs, float))
        self.n_checks += len(qs)
        return self._free(qs)


class NoCounter(CollisionChecker):
    """A checker without ``n_checks`` (wrapped by the counting checker)."""

    rail_position = 0.0

    def __init__(self):
        self.world = BoxWorld()

    def is_free(self, q):
        return bool(self.world._free(np.asarray(q, float)))

    def check(self, q):
        return self.world.check(q)


def tortuous_path(seed: int, checker: CollisionChecker, free_world: bool = False) -> np.ndarray:
    """A free zig-zag path from (0, 0) over the box to (1, 0), with many jittered vertices."""
    rng = np.random.default_rng(seed)
    corners = np.array([[0.0, 0.0], [0.1, 0.3], [0.3, 0.7], [0.5, 0.8], [0.7, 0.7], [0.9, 0.3], [1.0, 0.0]])
    pts = [corners[0]]
    for a, b in zip(corners[:-1], corners[1:]):
        for t in np.linspace(0, 1, 6)[1:]:
            q = a + t * (b - a)
            for _ in range(20):
                cand = q + (rng.normal(scale=0.04, size=2) if t < 1 else 0.0)
                if checker.segment_free(pts[-1], cand, RES):
                    pts.append(cand)
                    break
    path = np.array(pts)
    checker.segments.clear()
    assert np.array_equal(path[-1], corners[-1]) and len(path) > 25
    return path


def edges_free(checker: BoxWorld, path: np.ndarray) -> bool:
    return all(bool(checker._free(interpolate_segment(a, b, RES)).all()) for a, b in zip(path[:-1], path[1:]))


def test_divide_and_conquer_memory_is_reused_and_no_pair_is_checked_twice():
    checker = BoxWorld()
    path = tortuous_path(1, checker)
    memory = SegmentMemory()
    out = divide_and_conquer_fixpoint(path, checker, RES, memory)
    pairs = [frozenset(s) for s in checker.segments]
    assert len(pairs) == len(set(pairs)), "a vertex pair was checked twice"
    assert memory.hits > 0 and memory.misses == len(pairs)
    # One more pass on the fixpoint with the same memory: answered from memory alone, nothing changes.
    before = len(checker.segments)
    again = divide_and_conquer(out, checker, RES, memory)
    assert len(checker.segments) == before
    np.testing.assert_array_equal(again, out)
    # Without the memory, the passes repeat checks.
    fresh = BoxWorld()
    p = path
    while True:
        q = divide_and_conquer(p, fresh, RES)
        if len(q) == len(p):
            break
        p = q
    np.testing.assert_array_equal(p, out)
    assert len(fresh.segments) > before


def test_divide_and_conquer_iterates_to_a_fixpoint():
    checker = BoxWorld(lo=[0.2, -1.0], hi=[0.35, 0.6])     # a box where one pass is not enough
    path = tortuous_path(1, checker)
    one = divide_and_conquer(path, checker, RES)
    out = divide_and_conquer_fixpoint(path, checker, RES)
    assert len(out) < len(one) <= len(path)        # a second pass found more on this path
    assert len(divide_and_conquer(out, checker, RES)) == len(out)


def test_segment_memory_refuses_another_checker_or_resolution():
    memory = SegmentMemory()
    a, b = np.zeros(2), np.ones(2)
    first, other = BoxWorld(), BoxWorld()
    memory.segment_free(first, a, b, RES)
    assert memory.segment_free(first, b, a, RES) == first.segment_free(a, b, RES) and memory.hits == 1
    with pytest.raises(ValueError, match="checker"):
        memory.segment_free(other, a, b, RES)
    with pytest.raises(ValueError, match="resolution"):
        memory.segment_free(first, a, b, 2 * RES)


@pytest.mark.parametrize("smoother", SMOOTHERS)
@pytest.mark.parametrize("world", [BoxWorld, BatchedBoxWorld])
def test_smoothers_keep_ends_never_lengthen_and_every_edge_is_free(smoother, world):
    checker = world()
    for seed in range(3):
        path = tortuous_path(seed, checker)
        out = smooth_path(path, checker, np.random.default_rng(seed), smoother, RES, attempts=40)
        np.testing.assert_array_equal(out[0], path[0])
        np.testing.assert_array_equal(out[-1], path[-1])
        assert path_length(out) <= path_length(path) + 1e-12
        assert len(out) < len(path)
        assert edges_free(checker, out)
        again = smooth_path(path, checker, np.random.default_rng(seed), smoother, RES, attempts=40)
        np.testing.assert_array_equal(again, out)


def test_smooth_path_refuses_an_unknown_name_naming_the_choices():
    checker = BoxWorld()
    with pytest.raises(ValueError) as err:
        smooth_path(np.array([[0.0, 0.0], [1.0, 1.0]]), checker, np.random.default_rng(0), "spline")
    assert "smoother" in str(err.value) and all(name in str(err.value) for name in SMOOTHERS)
    assert DEFAULT_SMOOTHER in SMOOTHERS and {"shortcut", "divide_and_conquer"} <= set(SMOOTHERS)


def test_a_free_world_smooths_to_the_straight_line():
    checker = BoxWorld(lo=[5.0, 5.0], hi=[6.0, 6.0])
    path = tortuous_path(3, checker)
    out = smooth_path(path, checker, np.random.default_rng(0))
    assert len(out) == 2 and jaic(out) == pytest.approx(1.0)


def test_partial_shortcuts_cut_the_corners_vertex_only_smoothing_keeps():
    """Divide and conquer can only keep vertices (here the one above the box); shortcuts between points
    along the path cut across towards the box's corners: JAIC and length both improve."""
    checker = BatchedBoxWorld()
    path = tortuous_path(4, checker)
    dc = smooth_path(path, checker, np.random.default_rng(0), "divide_and_conquer")
    partial = partial_shortcut(dc, checker, np.random.default_rng(0), RES, attempts=60)
    assert jaic(partial) > jaic(dc) + 0.05 and path_length(partial) < path_length(dc)
    assert edges_free(checker, partial)
    default = smooth_path(path, checker, np.random.default_rng(0), DEFAULT_SMOOTHER, attempts=60)
    assert jaic(default) > jaic(dc) + 0.05 and edges_free(checker, default)


def test_via_shortcuts_pass_an_obstacle_on_its_near_side_where_straight_shortcuts_cannot():
    """A path round the long side of a box keeps going round it under straight shortcuts (every segment
    between two of its points passes below the box or through it); a shortcut through a via configuration
    can go over the top, the short way. Every edge stays free and the path only gets shorter."""
    checker = BatchedBoxWorld(lo=[0.4, -1.0], hi=[0.6, 0.0])
    start, goal = np.array([0.0, 0.3]), np.array([1.0, -0.3])
    assert not checker.segment_free(start, goal, RES)
    under = np.array([start, [0.3, -1.1], [0.7, -1.1], goal])
    assert edges_free(checker, under)
    straight = partial_shortcut(under, checker, np.random.default_rng(0), RES, attempts=2000, range_ratio=1.0)
    assert straight[:, 1].min() < -1.0                      # still under the box
    via = via_shortcut(under, checker, np.random.default_rng(0), RES, attempts=200)
    assert via[:, 1].min() > -1.0 and path_length(via) < 0.8 * path_length(straight)   # over it, much shorter
    assert edges_free(checker, via)
    np.testing.assert_array_equal(via[[0, -1]], under[[0, -1]])
    assert np.all(via >= under.min(axis=0)) and np.all(via <= under.max(axis=0))       # within the path's box
    # The default smoother takes the via stage for such a detour (its JAIC is below 0.90).
    default = smooth_path(under, checker, np.random.default_rng(0), attempts=200)
    assert jaic(default) > jaic(straight) and path_length(default) < 0.8 * path_length(straight)


def test_partial_shortcut_stops_after_max_empty_failures():
    blocked = BatchedBoxWorld(lo=[-10.0, -10.0], hi=[10.0, 10.0])      # every check fails
    path = np.column_stack([np.linspace(0.0, 2.0, 21), 0.3 * (np.arange(21) % 2)])
    partial_shortcut(path, blocked, np.random.default_rng(0), RES, attempts=50, max_empty=3)
    limited = blocked.n_checks
    blocked.n_checks = 0
    partial_shortcut(path, blocked, np.random.default_rng(0), RES, attempts=50)
    assert 0 < limited < blocked.n_checks


def test_batched_segment_check_agrees_with_the_plain_one():
    plain, batched = BoxWorld(), BatchedBoxWorld()
    rng = np.random.default_rng(5)
    for _ in range(200):
        a, b = rng.uniform(-0.2, 1.2, size=(2, 2))
        assert segment_free_batched(batched, a, b, RES) == plain.segment_free(a, b, RES)


def test_counting_checker_counts_and_keeps_the_batching_mode():
    assert batches_natively(BatchedBoxWorld()) and not batches_natively(BoxWorld())
    assert batches_natively(CountingChecker(BatchedBoxWorld()))
    assert not batches_natively(CountingChecker(NoCounter()))
    inner = NoCounter()
    wrapped = counted(inner)
    assert isinstance(wrapped, CountingChecker) and counted(BoxWorld()) is not None
    path = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    assert path_free_batched(wrapped, path, RES)
    expected = sum(len(interpolate_segment(a, b, RES)) for a, b in zip(path[:-1], path[1:]))
    assert check_count(wrapped) == expected
    batched = CountingChecker(BatchedBoxWorld())
    assert path_free_batched(batched, path, RES) and batched.n_checks == batched.inner.n_checks == expected


def test_a_point_at_an_edge_sample_splits_the_edge_into_the_same_samples():
    """Why partial shortcuts need not re-check the pieces of a cut edge: each piece, resampled at the same
    resolution, has exactly the edge's own samples on it (to rounding)."""
    rng = np.random.default_rng(0)
    for _ in range(500):
        a, b = rng.uniform(-3.0, 3.0, size=(2, 9))
        samples = interpolate_segment(a, b, RES)
        m = int(rng.integers(1, len(samples) - 1))
        first, second = interpolate_segment(a, samples[m], RES), interpolate_segment(samples[m], b, RES)
        assert len(first) == m + 1 and len(second) == len(samples) - m
        np.testing.assert_allclose(first, samples[:m + 1], rtol=0, atol=1e-12)
        np.testing.assert_allclose(second, samples[m:], rtol=0, atol=1e-12)
