"""The pipeline end to end on the simulated robot: frames → map → goal → path → Zenoh → simulated controllers.

The run is the suite's one demo (``demo_session`` in conftest.py); its recording is what is checked, and
the true row is rebuilt from its seed.
"""
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory

from harvest.app.demo import demo_world
from harvest.bridge import keys
from harvest.bridge.codec import decode
from harvest.control.types import ControllerStatus
from harvest.mapping.collision_scene import CollisionScene, CollisionSceneConfig
from harvest.planning.collision import FclChecker
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.types import PlanStatus
from harvest.recordings.reader import VIEW_SUFFIX, read_messages

from reference_sessions import DEMO_FRUIT, DEMO_SEED

# The boundaries of DESIGN.md, each of which must be a channel of its own in the session file.
BOUNDARY_KEYS = (keys.rgbd_frame(), keys.labelled_cloud(), keys.obstacle_map(), keys.target(), keys.goal(),
                 keys.plan(), keys.arm().goal, keys.arm().feedback, keys.arm().result,
                 keys.arm().state, keys.rail().goal, keys.rail().result, keys.rail().state)


def _messages(path, key):
    return [m for _, _, m in read_messages(path, topics=[key])]


@pytest.fixture(scope="module")
def motions(demo_session):
    """Per executed fruit: (plan, the arm goal that carried it to the fruit, its result, measured states)."""
    _, path = demo_session
    plans = [p for p in _messages(path, keys.plan()) if p.status is PlanStatus.SUCCESS]
    arm_goals = _messages(path, keys.arm().goal)
    results = {r.goal_id: r for r in _messages(path, keys.arm().result)}
    measured: dict[str, list] = {}
    for fb in _messages(path, keys.arm().feedback):
        measured.setdefault(fb.goal_id, []).append(fb.state.position)
    to_fruit = arm_goals[0::2]                # each fruit: out along the plan, then back home
    assert len(to_fruit) == len(plans)
    return [(p, g, results[g.goal_id], measured.get(g.goal_id, [])) for p, g in zip(plans, to_fruit)]


def test_some_fruit_is_executed_and_every_executed_fruit_reaches_its_goal(demo_session, motions):
    summary, path = demo_session
    goals = {g.fruit_instance: g for g in _messages(path, keys.goal())}
    assert summary["executed"] >= 1 and len(motions) == summary["path_found"]
    for f in summary["fruit"]:
        assert f["goal_found"] or f["reason"].startswith("no goal")
        if f["executed"]:
            assert f["final_error"] <= 1e-3, f"fruit {f['instance']}: final error {f['final_error']}"
    for plan, goal, result, _ in motions:
        assert result.status is ControllerStatus.SUCCEEDED, result.reason
        np.testing.assert_allclose(goal.trajectory.q[-1], plan.path[-1], atol=1e-9)
        assert any(np.allclose(plan.path[-1], g.q, atol=1e-12) for g in goals.values() if g.q.size)
        assert np.max(np.abs(result.final_state.position - plan.path[-1])) <= 1e-3


def test_executed_motion_is_collision_free_against_the_true_row_with_fcl(motions):
    arm = build_crops_arm()
    world = demo_world(DEMO_SEED, DEMO_FRUIT)
    truth = CollisionScene(world.row.as_obstacle_map(), CollisionSceneConfig(inflation=0.0))
    for plan, goal, _, states in motions:
        checker = FclChecker(arm, truth, plan.rail_position)
        # The commanded trajectory interpolated at 5 mrad, then every measured state of that motion.
        assert checker.path_free(goal.trajectory.q, resolution=0.005)
        assert len(states) >= 5
        for q in states:
            assert checker.is_free(q), checker.check(q).reason


def test_session_file_has_one_channel_per_boundary_and_every_message_decodes(demo_session):
    _, path = demo_session
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True)
        summary = reader.get_summary()
        topics = {ch.topic: ch for ch in summary.channels.values()}
        for key in BOUNDARY_KEYS:
            assert key in topics, f"no channel for {key}"
        assert len(topics) == len(summary.channels), "a topic has more than one channel"
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            assert schema.name and schema.data, f"channel {ch.topic} has no schema"
            if ch.topic.endswith(VIEW_SUFFIX):
                assert ch.message_encoding == "protobuf" and schema.name.startswith("foxglove.")
            else:
                assert keys.channel_type(ch.topic).__name__ == schema.name.rsplit(".", 1)[1]
        count = 0
        for schema, channel, message in reader.iter_messages():
            if not channel.topic.endswith(VIEW_SUFFIX):
                decode(schema.name, message.data)
                count += 1
    stage_counts = sum(n for cid, n in summary.statistics.channel_message_counts.items()
                       if not summary.channels[cid].topic.endswith(VIEW_SUFFIX))
    assert count == stage_counts > 50


def test_stage_channels_and_views_decode_with_an_independent_protobuf_reader(demo_session):
    """What Foxglove does: every channel decodes from the descriptors in the file alone (mcap-protobuf's
    reader, not our codec); clouds and frames are written once, the derived views are small."""
    _, path = demo_session
    clouds = {m.header.stamp_ns: m for _, _, m in read_messages(path, topics=[keys.labelled_cloud()])}
    maps = _messages(path, keys.obstacle_map())     # the scan's, then one per picked fruit (it leaves the map)
    maps_seen = 0
    seen, cloud_seen = set(), 0
    with open(path, "rb") as fh:
        reader = make_reader(fh, validate_crcs=True, decoder_factories=[ProtobufDecoderFactory()])
        for schema, channel, message, proto in reader.iter_decoded_messages():
            seen.add(schema.name)
            if channel.topic == keys.labelled_cloud():
                cloud = clouds[proto.header.stamp_ns]
                assert (proto.schema_major, proto.points.dtype, tuple(proto.points.shape)) == (1, "float32",
                                                                                           cloud.points.shape)
                assert proto.points.data == cloud.points.tobytes() and proto.labels.data == cloud.labels.tobytes()
                cloud_seen += 1
            if schema.name == "foxglove.SceneUpdate" and channel.topic.startswith(keys.obstacle_map()):
                omap = maps[maps_seen]
                n_cyl = sum(len(c.points) - 1 for c in (*omap.stems, *omap.wires)) + len(omap.fruit)
                assert len(proto.entities[0].cylinders) == n_cyl
                maps_seen += 1
    assert maps_seen == len(maps) and [len(m.fruit) for m in maps] == sorted((len(m.fruit) for m in maps),
                                                                              reverse=True)
    assert cloud_seen == len(clouds) > 0
    views = {s for s in seen if s.startswith("foxglove.")}
    assert views == {"foxglove.SceneUpdate", "foxglove.FrameTransform"}     # no second copy of clouds or images
    assert {"harvest.perception.RgbdFrame", "harvest.perception.LabelledCloud", "harvest.mapping.ObstacleMap"} <= seen


def test_fallback_planner_runs_after_a_time_out_and_says_so():
    """A region-guided planner that cannot finish in its budget hands over to RRT-Connect."""
    import dataclasses

    from harvest.app.pipeline import PipelineConfig, plan_motion
    from harvest.planning.fast_collision import FastChecker
    from harvest.planning.region_guided import RegionGuidedConfig
    from harvest.planning.types import PlanStatus

    from planning_problems import blocked_problem

    arm, scene, rail, home, q_goal = blocked_problem()
    checker = FastChecker(arm, scene, rail)
    cfg = PipelineConfig(region_guided=RegionGuidedConfig(timeout_s=1e-3, n_max=1))
    res = plan_motion(arm, cfg, checker, home, q_goal, np.random.default_rng(0))   # planning only: no bus
    assert res.status is PlanStatus.SUCCESS, res.reason
    assert res.reason.startswith("region_guided:") and "then rrt_connect" in res.reason
    no_fallback = dataclasses.replace(cfg, fallback_planner="")
    assert plan_motion(arm, no_fallback, checker, home, q_goal, np.random.default_rng(0)).status is PlanStatus.TIMEOUT


def test_the_target_fruit_blocks_the_path_unless_the_goal_itself_touches_it():
    """Bac 2015 leaves the target out of the goal check; the path keeps it as an obstacle when the goal is
    free of it, so no path passes through the fruit on its way to the pre-grasp pose beside it."""
    import dataclasses

    from harvest.app.pipeline import PipelineConfig, collision_world, planning_checkers
    from harvest.planning.chain import chain_of, fk_batch
    from harvest.planning.platform import world_T_base

    from reference_sessions import DEMO_REFERENCE

    arm = build_crops_arm()
    omap = _messages(DEMO_REFERENCE, keys.obstacle_map())[0]
    goal = _messages(DEMO_REFERENCE, keys.goal())[0]
    fruit = omap.fruit_by_instance(goal.fruit_instance)
    world = collision_world(arm, omap, PipelineConfig())
    fast, fcl, included = planning_checkers(arm, world, goal.rail_position, fruit.instance, goal.q)
    assert included and fast.is_free(goal.q) and fcl.is_free(goal.q)
    # The same fruit moved onto the tool centre point: the goal touches it, so it is left out (as Bac does).
    tcp = (world_T_base(goal.rail_position) @ fk_batch(chain_of(arm), goal.q[None])[0])[:3, 3]
    moved = dataclasses.replace(omap, fruit=tuple(dataclasses.replace(f, centre=tcp.copy()) if f.instance == fruit.instance
                                                  else f for f in omap.fruit))
    world = collision_world(arm, moved, PipelineConfig())
    fast, fcl, included = planning_checkers(arm, world, goal.rail_position, fruit.instance, goal.q)
    assert not included and fast.is_free(goal.q) and fcl.is_free(goal.q)
    assert not checkers_free_with(arm, world, goal, fruit)


def checkers_free_with(arm, world, goal, fruit) -> bool:
    """Whether the goal is free with the (moved) fruit kept as an obstacle."""
    from harvest.app.pipeline import checkers

    fast, _ = checkers(arm, world, goal.rail_position, -1)
    return fast.is_free(goal.q)
