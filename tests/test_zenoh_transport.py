"""Zenoh Bus: config building, pub/sub and request/reply between two sessions, recording hook, cross-process.

Sessions talk over loopback with multicast scouting off (one listens on a free port, the other connects);
every wait is an Event or a matching listener with a time-out, never a fixed sleep.
"""
from __future__ import annotations

import json
import multiprocessing
import threading

import numpy as np
import pytest

from harvest.bridge import keys
from harvest.bridge.bus import Bus, RemoteError, TransportTimeout, encoding_for, schema_from_encoding
from harvest.bridge.codec import codec_for, encode, message_diff
from harvest.bridge.keys import TopicTypeError
from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
from harvest.control.types import ControllerGoal, ControllerResult, ControllerStatus, JointState
from harvest.recordings.reader import read_messages, summarise
from harvest.recordings.recorder import McapRecorder

from message_examples import controller_goal, controller_result, example, labelled_cloud

WAIT_S = 10.0  # generous: the machine is shared; a healthy run takes milliseconds


def _json(conf, key):
    return json.loads(conf.get_json(key))


def test_default_config_is_peer_on_loopback_without_multicast():
    """With no options a node listens on loopback only (Zenoh's own default: every interface)."""
    for conf in (zenoh_config(), zenoh_config(connect=["tcp/127.0.0.1:7447"])):
        assert _json(conf, "mode") == "peer"
        assert _json(conf, "scouting/multicast/enabled") is False
        assert _json(conf, "listen/endpoints") == ["tcp/127.0.0.1:0"]
    assert _json(zenoh_config(listen=[]), "listen/endpoints") == []
    assert _json(zenoh_config(listen=["tcp/0.0.0.0:7447"]), "listen/endpoints") == ["tcp/0.0.0.0:7447"]


def _listening_addresses() -> list[str]:
    """Local addresses (hex, as /proc/net/tcp* writes them) of this process's listening TCP sockets."""
    import os

    inodes = set()
    for fd in os.listdir("/proc/self/fd"):
        try:
            target = os.readlink(f"/proc/self/fd/{fd}")
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    out = []
    for table in ("/proc/self/net/tcp", "/proc/self/net/tcp6"):
        with open(table) as fh:
            for line in fh.readlines()[1:]:
                cols = line.split()
                if cols[3] == "0A" and cols[9] in inodes:          # 0A = LISTEN
                    out.append(cols[1].split(":")[0])
    return out


def test_a_node_with_no_options_opens_its_port_on_loopback_only():
    """What the kernel says this process listens on, with one default session open: loopback only."""
    import zenoh

    before = set(_listening_addresses())
    with zenoh.open(zenoh_config()):
        opened = [a for a in _listening_addresses() if a not in before] or _listening_addresses()
    assert opened, "the session listens somewhere"
    loopback = {"0100007F", "00000000000000000000000001000000"}      # 127.0.0.1, ::1
    assert all(a in loopback for a in opened), opened


def test_config_file_and_cfg_overrides(tmp_path):
    path = tmp_path / "robot.json5"
    path.write_text('{ mode: "client", connect: { endpoints: ["tcp/10.0.0.2:7447"] }, // a router\n }')
    conf = zenoh_config(config_file=path, overrides=['scouting/multicast/enabled:false'])
    assert _json(conf, "mode") == "client"  # the file's value, not the embedded default
    assert _json(conf, "connect/endpoints") == ["tcp/10.0.0.2:7447"]
    assert _json(conf, "scouting/multicast/enabled") is False
    conf = zenoh_config(overrides=['connect/endpoints:["tcp/127.0.0.1:7999"]', 'mode:"peer"'])
    assert _json(conf, "connect/endpoints") == ["tcp/127.0.0.1:7999"]
    with pytest.raises(ValueError, match="key:value"):
        zenoh_config(overrides=["no-colon-here"])
    with pytest.raises(ValueError, match="mode"):
        zenoh_config(mode="satellite")


def test_free_endpoint_and_encoding_helpers():
    ep = free_loopback_endpoint()
    assert ep.startswith("tcp/127.0.0.1:") and int(ep.rsplit(":", 1)[1]) > 0
    assert schema_from_encoding(encoding_for("harvest.control.JointState")) == "harvest.control.JointState"
    assert schema_from_encoding(None) is None


@pytest.fixture
def recorder(tmp_path):
    with McapRecorder(tmp_path / "bus.mcap", command_line=["pytest"]) as rec:
        yield rec


@pytest.fixture
def buses(recorder):
    """Two sessions in one process: ``server`` listens on a free loopback port, ``client`` connects to it."""
    endpoint = free_loopback_endpoint()
    with Bus.open(zenoh_config(listen=[endpoint]), recorder=recorder) as server, \
            Bus.open(zenoh_config(listen=[], connect=[endpoint]), recorder=recorder) as client:
        yield server, client


def test_pub_sub_between_two_sessions(buses, recorder):
    server, client = buses
    key = keys.labelled_cloud()
    got, box = threading.Event(), []
    client.subscribe(key, lambda msg: (box.append(msg), got.set()))
    server.wait_for_subscribers(key, WAIT_S)
    cloud = labelled_cloud(np.random.default_rng(1))
    server.publish(key, cloud)
    assert got.wait(WAIT_S), "no message within the time-out"
    assert message_diff(cloud, box[0]) is None
    recorder.close()
    # Published by one Bus and received by the other, on one recorder: written once.
    assert summarise(recorder.path) == {key: {"schema": "harvest.perception.LabelledCloud", "count": 1}}


def test_wildcard_subscription_decodes_each_key_by_its_schema(buses):
    server, client = buses
    seen: dict[str, type] = {}
    both = threading.Event()

    def on_message(key, msg):
        seen[key] = type(msg)
        if len(seen) == 2:
            both.set()

    client.subscribe(keys.robot_wildcard(), on_message, with_key=True)
    server.wait_for_subscribers(keys.arm().state, WAIT_S)
    server.wait_for_subscribers(keys.plan(), WAIT_S)
    server.publish(keys.arm().state, example(JointState))
    server.publish(keys.plan(), example(keys.channel_type(keys.plan())))
    assert both.wait(WAIT_S)
    assert seen == {keys.arm().state: JointState, keys.plan(): keys.channel_type(keys.plan())}


def test_publish_refuses_the_wrong_type_for_a_stack_key(buses):
    server, _ = buses
    with pytest.raises(TopicTypeError):
        server.publish(keys.arm().state, example(ControllerGoal))


def _accept(goal: ControllerGoal) -> ControllerResult:
    return controller_result(np.random.default_rng(0), goal.goal_id, ControllerStatus.ACCEPTED)


def test_request_reply_between_two_sessions(buses, recorder):
    server, client = buses
    goal_key = keys.arm().goal
    server.serve(goal_key, _accept)
    reply = client.request(goal_key, controller_goal(np.random.default_rng(2), "g-42"), timeout_s=WAIT_S)
    assert isinstance(reply, ControllerResult)
    assert reply.goal_id == "g-42" and reply.status is ControllerStatus.ACCEPTED
    recorder.close()
    assert summarise(recorder.path) == {
        goal_key: {"schema": "harvest.control.ControllerGoal", "count": 1},
        keys.arm().goal_reply: {"schema": "harvest.control.ControllerResult", "count": 1},
    }
    assert [type(m) for _, _, m in read_messages(recorder.path)] == [ControllerGoal, ControllerResult]


def test_handler_error_is_raised_as_remote_error(buses):
    server, client = buses

    def refuse(goal):
        raise ValueError(f"goal {goal.goal_id} exceeds joint limits")

    server.serve(keys.rail().goal, refuse)
    with pytest.raises(RemoteError, match="exceeds joint limits"):
        client.request(keys.rail().goal, controller_goal(np.random.default_rng(3)), timeout_s=WAIT_S)


def test_request_without_a_queryable_times_out(buses):
    _, client = buses
    with pytest.raises(TransportTimeout) as info:
        client.request("test/nobody/home", example(JointState), timeout_s=0.3)
    assert info.value.key == "test/nobody/home"


# ---- across processes ---------------------------------------------------------------------------

def _serve_in_child(endpoint: str, ready, stop) -> None:
    """Child process: connect to the parent's endpoint and answer arm goals until told to stop."""
    with Bus.open(zenoh_config(listen=[], connect=[endpoint])) as bus:
        bus.serve(keys.arm().goal, _accept)
        ready.set()
        stop.wait(60.0)


def test_request_reply_across_processes():
    ctx = multiprocessing.get_context("spawn")
    endpoint = free_loopback_endpoint()
    ready, stop = ctx.Event(), ctx.Event()
    with Bus.open(zenoh_config(listen=[endpoint])) as bus:
        child = ctx.Process(target=_serve_in_child, args=(endpoint, ready, stop), daemon=True)
        child.start()
        try:
            assert ready.wait(60.0), "server process did not start"
            # request() itself waits for the queryable to be discovered and retries until it answers.
            reply = bus.request(keys.arm().goal, controller_goal(np.random.default_rng(4), "g-x"), timeout_s=30.0)
            assert reply.goal_id == "g-x" and reply.status is ControllerStatus.ACCEPTED
        finally:
            stop.set()
            child.join(timeout=15.0)
            if child.is_alive():
                child.terminate()
                child.join(timeout=5.0)
    assert child.exitcode == 0


def test_undecodable_sample_is_dropped_not_delivered(buses):
    server, client = buses
    key = keys.arm().state
    got, box = threading.Event(), []
    client.subscribe(key, lambda msg: (box.append(msg), got.set()))
    server.wait_for_subscribers(key, WAIT_S)
    # A foreign publisher: right encoding, corrupted payload (the position array has the wrong length).
    state_codec = codec_for(JointState)
    bad = state_codec.message_class.FromString(encode(example(JointState)))
    bad.position.shape[:] = [3]  # 9 values' bytes, declared as 3
    server.session.put(key, bad.SerializeToString(), encoding=encoding_for("harvest.control.JointState"))
    server.publish(key, example(JointState))
    assert got.wait(WAIT_S)
    assert len(box) == 1 and isinstance(box[0], JointState)
