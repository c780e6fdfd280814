"""The RealSense camera node on real SDK objects: recordings written through pyrealsense2's software device
(tests/realsense_recordings.py: the committed ROS 1 ``.bag`` and a ``.db3`` this SDK writes now) played
back by the SDK, converted to RgbdFrame, and published on a real loopback Zenoh session."""
import json
import sys
import threading
import time

import numpy as np
import pytest
import realsense_recordings as scene

from harvest.app.cli import main
from harvest.bridge import keys
from harvest.bridge.bus import Bus
from harvest.bridge.realsense_node import (
    FramesetConverter,
    RealSenseCameraNode,
    RealSenseError,
    RealSenseSource,
    RealSenseStream,
    UnsupportedColourFormat,
    default_rail_T_camera,
    import_pyrealsense2,
    world_T_rail,
)
from harvest.bridge.zenoh_config import free_loopback_endpoint, zenoh_config
from harvest.control.types import JointState
from harvest.core.header import Header
from harvest.perception.types import CaptureRequest, RgbdFrame

rs = import_pyrealsense2()
ROBOT = "rs"
RAIL_X = 0.3


@pytest.fixture(scope="module")
def db3(tmp_path_factory):
    path = tmp_path_factory.mktemp("realsense") / "scene.db3"
    scene.write_recording(rs, path)
    return path


@pytest.fixture(params=["bag", "db3"])
def recording(request, db3):
    return scene.BAG if request.param == "bag" else db3


def _index(frame: RgbdFrame) -> int:
    """Check a frame against the scene; the index of the scene frame it is."""
    c = frame.camera
    assert (c.width, c.height) == (scene.COLOUR_W, scene.COLOUR_H)      # depth aligned to the colour image
    assert (c.fx, c.fy, c.cx, c.cy) == pytest.approx((scene.COLOUR_FX, scene.COLOUR_FY, scene.COLOUR_PPX,
                                                      scene.COLOUR_PPY))
    assert frame.colour.dtype == np.uint8 and frame.depth.dtype == np.float32
    valid = frame.depth > 0
    np.testing.assert_allclose(frame.depth[valid], scene.DEPTH_MM * scene.DEPTH_UNITS_M, rtol=1e-6)
    hole = np.zeros_like(valid)
    hole[scene.HOLE_COLOUR] = True
    inner = np.zeros_like(valid)
    inner[scene.HOLE_COLOUR[0].start + 1:scene.HOLE_COLOUR[0].stop - 1,
          scene.HOLE_COLOUR[1].start + 1:scene.HOLE_COLOUR[1].stop - 1] = True
    assert not np.any(~valid & ~hole) and not np.any(valid & inner)   # no return exactly where the hole is (±1 px)
    index = int(frame.colour[0, 0, 2]) // 40
    np.testing.assert_array_equal(frame.colour, scene.colour_image(index))
    return index


def test_a_played_back_recording_gives_rgbd_frames_of_the_scene(recording):
    stream = RealSenseStream(RealSenseSource(bag=str(recording), real_time=False))
    assert stream.depth_scale_m == pytest.approx(scene.DEPTH_UNITS_M)
    converter = FramesetConverter(stream.depth_scale_m, stream.name)
    pose = world_T_rail(RAIL_X) @ default_rail_T_camera()
    stream.resume()
    indices = []
    while (frames := stream.next()) is not None:
        frame = converter.convert(frames, pose, 123)
        assert frame.header.stamp_ns == 123 and np.array_equal(frame.camera.world_T_camera, pose)
        indices.append(_index(frame))
    assert stream.ended()
    stream.close()
    # The ROS 1 bag plays every frame; this SDK's .db3 recorder loses the first colour frame (the syncer
    # then pairs the first depth with the second colour).
    assert indices == sorted(indices) and indices[-1] == scene.FRAMES - 1 and len(indices) >= scene.FRAMES - 1
    if recording == scene.BAG:
        assert indices == list(range(scene.FRAMES))


def _software_framesets(colour_format: str, wanted: int = 2, pushes: int = 12):
    """Framesets of both streams from a software device through a syncer (which pairs some pushes only)."""
    camera = scene.SoftwareCamera(rs, colour_format)
    sync = rs.syncer()
    camera.start(sync, sync)
    out = []
    for i in range(pushes):
        camera.push(i)
        ok, fs = sync.try_wait_for_frames(300)
        if ok and fs.size() == 2:
            fs.keep()
            out.append(fs)
        if len(out) == wanted:
            return camera, out
    raise AssertionError(f"{len(out)} of {wanted} colour + depth framesets from {pushes} software frames")


def test_bgr8_colour_becomes_rgb_and_other_formats_are_refused():
    converter = FramesetConverter(scene.DEPTH_UNITS_M)
    camera, framesets = _software_framesets("bgr8")
    for fs in framesets:
        _index(converter.convert(fs, np.eye(4), 1))    # the scene's RGB, though the stream was BGR
    camera.stop()
    camera, framesets = _software_framesets("yuyv", 1)
    with pytest.raises(UnsupportedColourFormat, match="colour format yuyv"):
        converter.convert(framesets[0], np.eye(4), 1)
    camera.stop()


@pytest.fixture
def buses():
    endpoint = free_loopback_endpoint()
    node_bus = Bus.open(zenoh_config(listen=[endpoint]))
    client = Bus.open(zenoh_config(listen=[], connect=[endpoint]))
    yield node_bus, client
    client.close()
    node_bus.close()


def _collect(client):
    got, cond = [], threading.Condition()

    def on_frame(frame):
        with cond:
            got.append(frame)
            cond.notify_all()
    client.subscribe(keys.rgbd_frame(ROBOT), on_frame)
    return got, cond


def _rail_state(x: float) -> JointState:
    return JointState(Header(time.time_ns(), "world"), ("rail",), np.array([x]), np.zeros(1))


def test_the_node_streams_a_recording_on_the_frame_key_posed_at_the_rail_it_hears(buses):
    node_bus, client = buses
    got, cond = _collect(client)
    node = RealSenseCameraNode(node_bus, RealSenseSource(bag=str(scene.BAG), real_time=False), ROBOT)
    node_bus.wait_for_subscribers(keys.rgbd_frame(ROBOT), 5.0)
    assert not node.finished.wait(0.3) and node.frames_published == 0     # no pose yet: the recording waits
    client.wait_for_subscribers(keys.rail(ROBOT).state, 5.0)
    client.publish(keys.rail(ROBOT).state, _rail_state(RAIL_X))
    assert node.finished.wait(10.0) and not node.failed and "end of the recording" in node.reason
    # Every frame the SDK's playback hands over is published. It has handed over 3 of the 4 in two of about
    # ten full runs (not reproduced alone, even with a slow reader), as its .db3 recorder loses one above.
    assert scene.FRAMES - 1 <= node.frames_published <= scene.FRAMES
    with cond:    # frames are a drop-oldest stream (bridge/qos.py): a loaded machine may drop one
        cond.wait_for(lambda: len(got) == node.frames_published, 5.0)
    node.close()
    indices = [_index(f) for f in got]
    assert got and indices == sorted(set(indices)) and set(indices) <= set(range(scene.FRAMES))
    pose = world_T_rail(RAIL_X) @ default_rail_T_camera()
    assert all(np.array_equal(f.camera.world_T_camera, pose) for f in got)
    assert got[0].camera.world_T_camera[0, 3] == pytest.approx(RAIL_X + 0.5)   # the sim's camera offset
    assert all(f.header.stamp_ns > 0 for f in got) and [f.header.stamp_ns for f in got] == \
        sorted(f.header.stamp_ns for f in got)


def test_a_triggered_node_serves_capture_requests_like_the_sim_camera(buses, tmp_path):
    node_bus, client = buses
    long = tmp_path / "long.db3"
    scene.write_recording(rs, long, frames=90)    # 3 s at the recorded rate
    got, cond = _collect(client)
    node = RealSenseCameraNode(node_bus, RealSenseSource(bag=str(long)), ROBOT, trigger=True, rail_position_m=RAIL_X)
    here = RAIL_X + float(default_rail_T_camera()[0, 3])
    client.wait_for_queryable(keys.camera_capture(ROBOT), 5.0)
    reply = client.request(keys.camera_capture(ROBOT), CaptureRequest(Header(time.time_ns(), "world"), here))
    assert reply.ok and reply.frames == 1, reply.reason
    with cond:
        assert cond.wait_for(lambda: got, 5.0)
    assert got[0].header.stamp_ns == reply.frame_stamp_ns and got[0].camera.world_T_camera[0, 3] == pytest.approx(here)
    _index(got[0])
    away = client.request(keys.camera_capture(ROBOT), CaptureRequest(Header(time.time_ns(), "world"), here + 0.2))
    assert not away.ok and "asked for x=" in away.reason
    assert node.finished.wait(10.0)
    ended = client.request(keys.camera_capture(ROBOT), CaptureRequest(Header(time.time_ns(), "world"), here))
    assert not ended.ok and "end of the recording" in ended.reason
    node.close()


def test_a_missing_or_garbage_recording_is_a_typed_error(tmp_path):
    with pytest.raises(RealSenseError, match="missing.bag: no such recording file") as info:
        RealSenseStream(RealSenseSource(bag=str(tmp_path / "missing.bag")))
    assert info.value.source == str(tmp_path / "missing.bag")
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"not a rosbag\n" * 10)
    with pytest.raises(RealSenseError, match="garbage.bag: not a readable RealSense recording"):
        RealSenseStream(RealSenseSource(bag=str(garbage)))
    text = tmp_path / "notes.txt"
    text.write_text("hello")
    with pytest.raises(RealSenseError, match="not a RealSense recording"):
        RealSenseStream(RealSenseSource(bag=str(text)))


def test_the_cli_refuses_a_bad_recording_in_one_line_and_plays_a_good_one(tmp_path, capsys, monkeypatch):
    for bad in (tmp_path / "missing.bag", tmp_path / "garbage.bag"):
        if bad.name == "garbage.bag":
            bad.write_bytes(b"\x00" * 64)
        assert main(["node", "camera", "--source", "realsense", "--bag", str(bad), "--stream"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and str(bad) in err and "Traceback" not in err
    assert main(["node", "camera", "--bag", str(scene.BAG)]) == 2
    assert "only with `harvest node camera --source realsense`" in capsys.readouterr().err
    # Played at its recorded rate, the node exits at the end of the recording.
    assert main(["node", "camera", "--source", "realsense", "--bag", str(scene.BAG), "--stream",
                 "--rail-x", str(RAIL_X), "--robot", ROBOT]) == 0
    ready, finished = (json.loads(line) for line in capsys.readouterr().out.splitlines())
    assert ready == {"node": "camera", "ready": True, "source": f"recording {scene.BAG}", "trigger": False}
    # Real-time playback, as a camera: the SDK drops a frameset the node has not taken in time (seen here
    # once under load, 3 of 4), and the finished line counts what was published.
    assert finished["finished"] is True and 1 <= finished["frames"] <= scene.FRAMES
    # Without pyrealsense2: exit 2 and how to install it.
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    assert main(["node", "camera", "--source", "realsense", "--serial", "123"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pyrealsense2 is not installed: pip install pyrealsense2" in err


def test_the_default_mount_is_the_simulated_platform_cameras():
    from harvest.app.pipeline import PipelineConfig
    from harvest.sim.rgbd_camera import platform_camera_pose
    from harvest.sim.world import SimWorldConfig

    world = SimWorldConfig()
    sim_mount = platform_camera_pose(PipelineConfig().camera_offset_x_m, world.camera_y_m, world.camera_z_m)
    assert np.allclose(default_rail_T_camera(), sim_mount)
