"""Fuzzing the input keys of live nodes: generated payloads (hypothesis) put or queried over a real Zenoh
link into the controller, camera, perception and mapping nodes on their own session.

Each input key gets ``HARVEST_FUZZ_EXAMPLES`` payloads (default 500 here, to keep the suite to minutes;
the issue's 10k: ``HARVEST_FUZZ_EXAMPLES=10000 ./dev pytest tests/test_bus_fuzz.py``): arbitrary bytes,
valid messages with a few bytes flipped, cut or inserted, messages of another type, hostile protobuf
(deep nesting, huge lengths), valid messages of the key's own type, under the key's encoding, another
schema's, or none. Held: no node crashes; every query is answered (a reply or a typed refusal); every
sample is delivered or dropped and counted (received = delivered + dropped, per key); the arm never
moves; and the nodes still serve their owner afterwards.
"""
import os
import time

import numpy as np
import pytest
import zenoh
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from harvest.app.demo import demo_world
from harvest.bridge import keys
from harvest.bridge.bus import Bus, encoding_for
from harvest.bridge.camera_node import SimCameraNode
from harvest.bridge.codec import codec_for, registered_types
from harvest.bridge.controller_node import Commander, ControllerClient, ControllerNode
from harvest.bridge.stage_nodes import MappingNode, PerceptionNode
from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
from harvest.control.time_parameterisation import time_parameterise
from harvest.control.types import ControllerStatus, EStop
from harvest.core.header import Header
from harvest.planning.crops_arm import build_crops_arm
from harvest.planning.goal_configuration import home_configuration
from harvest.sim.robot import SimRobot, arm_limits

from message_examples import BUILDERS, mutate, nested, varint

EXAMPLES = int(os.environ.get("HARVEST_FUZZ_EXAMPLES", "500"))
ROBOT = "fz"
TYPES = registered_types()


def _hostile() -> list[bytes]:
    return [nested(3000), bytes([(15 << 3) | 3]) * 5000, bytes([(3 << 3) | 2]) + varint(2**62) + b"x",
            bytes([(1 << 3) | 0]) + varint(2**64 - 1), bytes([(1 << 3) | 0]) + b"\xff" * 20, b""]


def payloads(own: type):
    """(payload bytes, schema name or None) for a key carrying ``own``."""
    own_name = codec_for(own).schema_name
    valid = st.builds(lambda cls, seed: (cls, codec_for(cls).encode(BUILDERS[cls](np.random.default_rng(seed)))),
                      st.sampled_from(TYPES), st.integers(0, 2**32 - 1))
    edits = st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255), st.sampled_from(["flip", "cut", "insert"])),
                     min_size=1, max_size=3)
    own_valid = st.integers(0, 2**32 - 1).map(lambda s: codec_for(own).encode(BUILDERS[own](np.random.default_rng(s))))
    data = st.one_of(st.binary(max_size=300), own_valid, st.builds(mutate, own_valid, edits),
                     valid.map(lambda cv: cv[1]), st.sampled_from(_hostile()))
    schema = st.one_of(st.just(own_name), st.just(own_name), st.sampled_from([codec_for(c).schema_name for c in TYPES]),
                       st.none(), st.just("harvest.nope.Nothing"))
    return st.tuples(data, schema)


@pytest.fixture(scope="module")
def live_nodes():
    endpoint = free_loopback_endpoint()
    node_bus = Bus.open(zenoh_config(listen=[endpoint]))
    robot = SimRobot.create()
    nodes = [ControllerNode(node_bus, robot.arm_controller, ROBOT), ControllerNode(node_bus, robot.rail_controller, ROBOT),
             SimCameraNode(node_bus, demo_world(0, 1), 0.5, ROBOT, trigger=True, state_timeout_s=0.5),
             PerceptionNode(node_bus, ROBOT), MappingNode(node_bus, ROBOT)]
    fuzzer = zenoh.open(zenoh_config(listen=[], connect=[endpoint]))
    owner_bus = Bus.open(zenoh_config(listen=[], connect=[endpoint]))
    time.sleep(0.5)
    start = robot.arm_driver.read()[0].copy()   # the encoders' reading before any fuzz
    yield node_bus, fuzzer, owner_bus, robot, start
    for n in nodes:
        n.close()
    owner_bus.close()
    fuzzer.close()
    node_bus.close()


PUT_KEYS = {
    "arm cancel": keys.arm(ROBOT).cancel, "rail cancel": keys.rail(ROBOT).cancel, "estop": keys.estop(ROBOT),
    "estop reset": keys.estop_reset(ROBOT), "heartbeat": keys.heartbeat(ROBOT),
    "rail state (camera input)": keys.rail(ROBOT).state, "rgbd frame (perception input)": keys.rgbd_frame(ROBOT),
    "labelled cloud (mapping input)": keys.labelled_cloud(ROBOT),
}
QUERY_KEYS = {"arm goal": keys.arm(ROBOT).goal, "rail goal": keys.rail(ROBOT).goal,
              "camera capture": keys.camera_capture(ROBOT)}
FUZZ_SETTINGS = settings(max_examples=EXAMPLES, deadline=None, database=None, derandomize=True,
                         suppress_health_check=list(HealthCheck))


def _put(fuzzer, key, data, schema):
    if schema is None:
        fuzzer.put(key, data)
    else:
        fuzzer.put(key, data, encoding=encoding_for(schema))


@pytest.mark.parametrize("name", list(PUT_KEYS))
def test_every_fuzzed_sample_is_delivered_or_dropped_and_counted(live_nodes, name):
    node_bus, fuzzer, *_ = live_nodes
    key = PUT_KEYS[name]
    before = node_bus.received(key)
    sent = [0]

    @FUZZ_SETTINGS
    @given(payloads(keys.channel_type(key)))
    def fuzz(case):
        _put(fuzzer, key, *case)
        sent[0] += 1

    fuzz()
    assert sent[0] >= EXAMPLES
    deadline = time.monotonic() + 30
    while node_bus.received(key) - before < sent[0] and time.monotonic() < deadline:
        time.sleep(0.05)
    received = node_bus.received(key) - before
    assert received >= sent[0], f"{name}: {received} of {sent[0]} samples arrived"
    time.sleep(1.0)   # streams hand their newest samples to a worker: let it finish
    by_reason = {reason: per_key[key] for reason, per_key in node_bus.drops().items() if key in per_key}
    dropped = sum(by_reason.values())
    assert node_bus.received(key) == node_bus.delivered(key) + dropped, (name, by_reason)
    assert dropped > 0   # the fuzz did reach the decode guard


@pytest.mark.parametrize("name", list(QUERY_KEYS))
def test_every_fuzzed_query_is_answered(live_nodes, name):
    node_bus, fuzzer, *_ = live_nodes
    key = QUERY_KEYS[name]
    answered = [0]

    @FUZZ_SETTINGS
    @given(payloads(keys.channel_type(key)))
    def fuzz(case):
        data, schema = case
        replies = list(fuzzer.get(key, payload=data, encoding=encoding_for(schema) if schema else None, timeout=5.0))
        assert replies, f"{name}: a query got no reply"
        answered[0] += 1

    fuzz()
    assert answered[0] >= EXAMPLES


def test_after_the_fuzz_the_arm_has_not_moved_and_its_owner_still_commands_it(live_nodes):
    _, _, owner_bus, robot, start = live_nodes
    arm = build_crops_arm()
    home = home_configuration(arm)
    assert np.array_equal(robot.arm_driver.read()[0], start), "the fuzz moved the arm"
    commander = Commander(owner_bus, ROBOT, "planner")
    try:
        # The fuzz may have engaged the latched e-stop with a valid message: its owner resets it.
        owner_bus.publish(keys.estop_reset(ROBOT), EStop(Header(time.time_ns(), "world"), "planner", False, "fuzzed"))
        client = ControllerClient(owner_bus, "arm", commander)
        state = client.wait_for_state(5.0)
        time.sleep(0.5)
        lim = arm_limits(arm)
        target = home.copy()
        target[2] += 0.02
        traj = time_parameterise(np.stack([home, target]), state.joint_names, lim.velocity, lim.acceleration,
                                 Header(time.time_ns(), "base"))
        result = client.execute(client.goal(traj), timeout_s=30.0)
        assert result.status is ControllerStatus.SUCCEEDED, result.reason
        assert abs(robot.arm_driver.read()[0][2] - target[2]) < 1e-3
    finally:
        commander.close()
