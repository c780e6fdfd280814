"""Sensor paths: RGB-D back-projection geometry, stereo rectification/disparity/cloud, bad input."""
import numpy as np
import pytest

from harvest.core.header import Header, InvalidMessage
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.rgbd_cloud import RgbdCloudConfig, rgbd_to_cloud, rgbd_to_sensor_cloud
from harvest.perception.stereo_cloud import StereoCloud, stereo_to_sensor_cloud
from harvest.perception.types import CameraModel, RgbdFrame, StereoFrame
from harvest.sim.crop_row import CropRowConfig, generate_crop_row
from harvest.sim.rgbd_camera import (
    Lighting,
    RgbdCameraConfig,
    RgbdScene,
    SimRgbdCamera,
    cast_view,
    look_at_pose,
    platform_camera_pose,
    shade,
)
from harvest.sim.stereo_camera import SimStereoCamera, StereoCameraConfig


def _camera(w=64, h=48, pose=None):
    return CameraModel(Header(0, "cam"), w, h, 50.0, 52.0, 31.0, 23.5, np.eye(4) if pose is None else pose)


@pytest.fixture(scope="module")
def scene():
    row = generate_crop_row(CropRowConfig(n_fruit=4), np.random.default_rng(11))
    return row, RgbdScene(row)


def test_back_projection_of_a_plane_follows_the_pinhole_model():
    cam = _camera(pose=platform_camera_pose(0.3))
    depth = np.full((48, 64), 0.8, np.float32)
    depth[:, :3] = 0.0                                      # a band of missing returns
    colour = np.zeros((48, 64, 3), np.uint8)
    colour[..., 0] = np.arange(64, dtype=np.uint8)[None]
    sc = rgbd_to_sensor_cloud(RgbdFrame(Header(5, "cam"), cam, colour, depth))
    v, u = np.divmod(sc.pixel_index, 64)
    assert len(sc.cloud) == 48 * 61 and np.all(u >= 3) and sc.reason == ""
    # Camera at y = -0.25 looking along +y: depth becomes world y; image x → world x, image y → −z.
    p = sc.cloud.points.astype(float)
    np.testing.assert_allclose(p[:, 1], -0.25 + 0.8, atol=1e-6)
    np.testing.assert_allclose(p[:, 0], 0.3 + (u - 31.0) * 0.8 / 50.0, atol=1e-5)
    np.testing.assert_allclose(p[:, 2], 0.9 - (v - 23.5) * 0.8 / 52.0, atol=1e-5)
    np.testing.assert_array_equal(sc.cloud.colours[:, 0], u)
    assert sc.cloud.header.stamp_ns == 5 and sc.cloud.header.frame_id == "world"


def test_stereo_depth_matches_truth_on_a_rendered_row(scene):
    row, rs = scene
    r = SimStereoCamera().render(rs, platform_camera_pose(0.2), 0, np.random.default_rng(3))
    sc = StereoCloud()(r.frame)
    true_depth = r.true_depth.reshape(-1)[sc.pixel_index]
    cam_T_world = np.linalg.inv(r.frame.left_camera.world_T_camera)
    z = (sc.cloud.points.astype(float) @ cam_T_world[:3, :3].T + cam_T_world[:3, 3])[:, 2]
    on_surface = true_depth > 0
    err = np.abs(z[on_surface] - true_depth[on_surface])
    # σ_z = z²/(f·b)·σ_d ≈ 0.8²/(460·0.06)·0.25 px ≈ 6 mm for a quarter-pixel disparity error.
    assert np.median(err) < 0.006
    covered = np.count_nonzero(on_surface) / np.count_nonzero(r.true_depth > 0)
    assert covered > 0.8


def test_stereo_rectification_of_a_toed_in_rig(scene):
    """Right camera yawed by 1.5° about its y axis: without rectification SGBM would fail."""
    row, rs = scene
    cfg = StereoCameraConfig()
    left_pose = platform_camera_pose(0.25)
    yaw = np.radians(1.5)
    left_T_right = np.eye(4)
    left_T_right[:3, :3] = [[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]]
    left_T_right[0, 3] = cfg.baseline_m
    right_pose = left_pose @ left_T_right
    rng = np.random.default_rng(4)
    cams, images, truth = [], [], None
    light = Lighting.draw(cfg, left_pose, rng)
    for pose in (left_pose, right_pose):
        cam = CameraModel(Header(0, "s"), cfg.width, cfg.height, cfg.fx, cfg.fy, 319.5, 239.5, pose)
        hits = cast_view(rs, cam.intrinsic_matrix, pose, cfg.width, cfg.height)
        images.append(shade(rs, hits, light, cfg, rng))
        cams.append(cam)
        truth = hits.depth if truth is None else truth
    frame = StereoFrame(Header(0, "s"), cams[0], cams[1], images[0], images[1])
    sc = stereo_to_sensor_cloud(frame)
    # Pixels of the rectified image are not the raw left pixels, so compare in 3-D: distance of each
    # point from the nearest true surface.
    from harvest.perception.open3d_loader import o3d

    assert len(sc.cloud) > 0.5 * np.count_nonzero(truth > 0)
    dist = rs.scene.compute_distance(o3d.core.Tensor(sc.cloud.points)).numpy()
    assert np.median(dist) < 0.005
    # The ideal rig's fast path gives the same kind of result (sanity for the comparison itself).
    ideal = SimStereoCamera().render(rs, left_pose, 0, np.random.default_rng(4))
    d_ideal = rs.scene.compute_distance(o3d.core.Tensor(StereoCloud()(ideal.frame).cloud.points)).numpy()
    assert np.median(dist) < 2.0 * np.median(d_ideal) + 0.001


def test_inf_and_nan_depth_are_typed_errors():
    cam = _camera()
    depth = np.full((48, 64), 0.8, np.float32)
    depth[0, 0] = np.inf
    with pytest.raises(InvalidMessage, match="RgbdFrame.depth: 1 non-finite"):
        RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), depth)
    depth[0, 0] = np.nan
    with pytest.raises(InvalidMessage, match="non-finite"):
        RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), depth)


def test_zero_depth_gives_an_empty_valid_cloud_with_a_reason():
    cam = _camera()
    frame = RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32))
    sc = rgbd_to_sensor_cloud(frame)
    assert len(sc.cloud) == 0 and "no valid depth" in sc.reason and sc.pixel_index.shape == (0,)
    out = ColourSegmenter().segment(sc.cloud)
    assert len(out) == 0


def test_out_of_range_depth_is_dropped_not_projected():
    cam = _camera()
    depth = np.full((48, 64), 0.05, np.float32)     # nearer than the sensor's minimum
    depth[10, 10] = 40.0                            # far beyond the row
    depth[20, 20] = 1.0
    sc = rgbd_to_sensor_cloud(RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), depth))
    assert sc.pixel_index.tolist() == [20 * 64 + 20]


@pytest.mark.parametrize("colour_shape,depth_dtype,match", [
    ((48, 65, 3), np.float32, "RgbdFrame.colour: shape"),
    ((48, 64, 3), np.float64, "RgbdFrame.depth: dtype"),
    ((48, 64), np.float32, "RgbdFrame.colour: shape"),
])
def test_mismatched_sizes_and_wrong_dtypes_are_typed_errors(colour_shape, depth_dtype, match):
    with pytest.raises(InvalidMessage, match=match):
        RgbdFrame(Header(0, "cam"), _camera(), np.zeros(colour_shape, np.uint8), np.ones((48, 64), depth_dtype))


def test_wrong_colour_dtype_and_negative_depth_are_typed_errors():
    with pytest.raises(InvalidMessage, match="RgbdFrame.colour: dtype"):
        RgbdFrame(Header(0, "cam"), _camera(), np.zeros((48, 64, 3), np.float32), np.ones((48, 64), np.float32))
    with pytest.raises(InvalidMessage, match="negative"):
        RgbdFrame(Header(0, "cam"), _camera(), np.zeros((48, 64, 3), np.uint8), -np.ones((48, 64), np.float32))


def test_stereo_size_mismatch_and_bad_baseline_are_typed_errors():
    right = np.eye(4)
    right[0, 3] = 0.06
    with pytest.raises(InvalidMessage, match="StereoFrame.right_camera: size"):
        StereoFrame(Header(0, "s"), _camera(), _camera(w=65, pose=right), np.zeros((48, 64, 3), np.uint8),
                    np.zeros((48, 65, 3), np.uint8))
    above = np.eye(4)
    above[1, 3] = 0.06                           # a vertical rig: not a horizontal baseline
    frame = StereoFrame(Header(0, "s"), _camera(), _camera(pose=above), np.zeros((48, 64, 3), np.uint8),
                        np.zeros((48, 64, 3), np.uint8))
    with pytest.raises(InvalidMessage, match="baseline"):
        StereoCloud()(frame)
    with pytest.raises(InvalidMessage, match="expected a StereoFrame"):
        StereoCloud()(np.zeros((48, 64, 3), np.uint8))


def test_blank_stereo_pair_gives_an_empty_valid_cloud_with_a_reason():
    right = np.eye(4)
    right[0, 3] = 0.06
    cams = (_camera(w=160, h=120), _camera(w=160, h=120, pose=right))
    frame = StereoFrame(Header(0, "s"), *cams, np.zeros((120, 160, 3), np.uint8), np.zeros((120, 160, 3), np.uint8))
    sc = StereoCloud()(frame)
    assert len(sc.cloud) == 0 and "no valid disparity" in sc.reason


def test_rgbd_path_is_deterministic_and_row_major(scene):
    row, rs = scene
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.2), 0, np.random.default_rng(0))
    a, b = rgbd_to_sensor_cloud(r.frame), rgbd_to_sensor_cloud(r.frame)
    assert np.all(np.diff(a.pixel_index) > 0)
    assert np.array_equal(a.cloud.points, b.cloud.points)
    assert np.array_equal(rgbd_to_cloud(r.frame).points, a.cloud.points)


def test_end_effector_camera_sees_a_fruit_from_close(scene):
    from harvest.perception.types import Label
    from harvest.sim.rgbd_camera import end_effector_camera_pose

    row, rs = scene
    f = row.fruit[0]
    eye = f.centre + np.array([0.0, -0.3, 0.05])
    world_T_ee = look_at_pose(eye, f.centre)
    pose = end_effector_camera_pose(world_T_ee)
    np.testing.assert_allclose(pose[:3, 2], world_T_ee[:3, 2])            # looks along the approach axis
    r = SimRgbdCamera(RgbdCameraConfig(depth_noise=False)).render(rs, pose, 0, np.random.default_rng(0))
    mask = (r.true_labels == Label.FRUIT) & (r.true_instances == f.instance)
    assert mask.sum() > 5000      # a 70–100 mm fruit at 0.3 m fills a large part of the image


def test_stereo_median_aperture_beyond_five_is_refused():
    """OpenCV filters 16-bit disparities with a 3 or 5 pixel median only; a 7 used to be ignored silently."""
    from harvest.perception.stereo_cloud import StereoCloudConfig

    for ok in (0, 3, 5):
        assert StereoCloudConfig(median_ksize=ok).median_ksize == ok
    for bad in (1, 4, 7):
        with pytest.raises(ValueError, match="median_ksize"):
            StereoCloudConfig(median_ksize=bad)


def test_pixels_without_a_return_become_free_beams_and_a_blind_frame_gives_none():
    """A no-return pixel (or one beyond the depth range) says nothing was nearer than no_return_free_m: its
    beam's end, that far along the pixel's ray, is in free_beam_ends; a pixel with a return, or nearer than
    the minimum (an artefact, not open space), is not. A frame without any return is a blind sensor."""
    cam = _camera()
    depth = np.zeros((48, 64), np.float32)
    depth[:, :32] = 1.0                              # left half sees a wall
    depth[0, 40] = 0.05                              # an artefact nearer than the minimum
    frame = RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), depth)
    config = RgbdCloudConfig(no_return_free_m=1.4, no_return_stride=4)
    ends = rgbd_to_sensor_cloud(frame, config).cloud.free_beam_ends
    origin = cam.world_T_camera[:3, 3]
    assert len(ends) == 12 * 8 - 1                   # every 4th pixel of the right half, less the artefact
    np.testing.assert_allclose(np.linalg.norm(ends - origin, axis=1), 1.4, rtol=1e-5)
    back = (ends - origin) @ cam.world_T_camera[:3, :3]   # camera frame: x right, z forward
    u = cam.fx * back[:, 0] / back[:, 2] + cam.cx
    assert np.all(u >= 32 - 1e-3)                    # all in the half without returns
    off = rgbd_to_sensor_cloud(frame, RgbdCloudConfig(no_return_free_m=0.0)).cloud.free_beam_ends
    assert off.shape == (0, 3)
    blind = RgbdFrame(Header(0, "cam"), cam, np.zeros((48, 64, 3), np.uint8), np.zeros((48, 64), np.float32))
    assert rgbd_to_sensor_cloud(blind, config).cloud.free_beam_ends.shape == (0, 3)
    with pytest.raises(ValueError, match="no_return_free_m"):
        RgbdCloudConfig(no_return_free_m=-1.0)


def test_halo_guard_drops_the_near_side_of_a_disparity_jump_only():
    from harvest.perception.stereo_cloud import _near_side_of_edges

    disp = np.full((20, 40), 10.0, np.float32)
    disp[:, 20:] = 30.0                         # a near surface from column 20 on
    valid = np.ones(disp.shape, bool)
    valid[:, :3] = False                        # invalid pixels next to valid ones make no edge
    near = _near_side_of_edges(disp, valid, 2, 2.0)
    cols = np.flatnonzero(near.any(axis=0))
    assert cols.tolist() == [20, 21]            # the near side, within 2 px of the jump; the far side kept
    assert not _near_side_of_edges(disp, valid, 2, 25.0).any()    # a 20 px jump is below a 25 px threshold


def test_halo_guard_sees_a_jump_onto_pixels_sgbm_left_unmatched_when_told_they_are_far():
    """A near surface fattened up to an occlusion (lit pixels SGBM rejected, no valid far pixel in reach):
    no jump between valid pixels, but with the unmatched pixels as the far side its edge is found."""
    from harvest.perception.stereo_cloud import _near_side_of_edges

    disp = np.full((20, 40), 30.0, np.float32)
    valid = np.ones(disp.shape, bool)
    valid[:, :12] = False                       # unmatched (an occlusion), then the near surface
    lit = np.ones(disp.shape, bool)
    assert not _near_side_of_edges(disp, valid, 2, 2.0).any()
    near = _near_side_of_edges(disp, valid, 2, 2.0, lit)
    assert np.flatnonzero(near.any(axis=0)).tolist() == [12, 13]
    dark = np.zeros(disp.shape, bool)           # unlit pixels are unknown, not far: no edge
    assert not _near_side_of_edges(disp, valid, 2, 2.0, dark).any()


def test_halo_guard_keeps_background_off_the_crop_depth_in_a_randomised_frame():
    """The randomised domain's background lies 1.2–2 m behind the row; block matching drags the pixels next
    to the crop onto its depth. With the guard fewer background pixels get a return at the crop's range."""
    from dataclasses import replace

    from harvest.experiments.bench_perception import render_frame
    from harvest.experiments.perception_setup import perception_setup
    from harvest.perception.stereo_cloud import StereoCloudConfig

    setup = perception_setup("sweet_pepper", "randomised", None, n_fruit=4)
    frame = render_frame(setup.row, setup, np.random.default_rng([31, 0]), 0).stereo
    out = {}
    guard = StereoCloudConfig().edge_guard_px
    for key, changes in (("off", {"edge_guard_px": 0}), ("valid_only", {"unmatched_is_far": False}), ("on", {})):
        sc = StereoCloud(replace(StereoCloudConfig(), **changes))(frame.frame)
        bg = frame.true_background.reshape(-1)[sc.pixel_index]
        rng_m = np.linalg.norm(sc.cloud.points - frame.frame.left_camera.world_T_camera[:3, 3], axis=1)
        out[key] = (int(np.count_nonzero(bg & (rng_m < 1.5))), int(np.count_nonzero(~bg)))
    (halo_off, crop_off), (halo_valid, _), (halo_on, crop_on) = out["off"], out["valid_only"], out["on"]
    assert guard > 0 and halo_off > 0
    assert halo_valid < 0.75 * halo_off          # jumps between matched pixels only (here 2359 → 1461)
    assert halo_on < 0.5 * halo_valid            # and onto the pixels SGBM left unmatched (→ 411)
    assert crop_on > 0.6 * crop_off              # the true edge pixels go too (about a third here)
