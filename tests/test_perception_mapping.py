"""Perception and mapping on a synthetic row with known truth."""
import numpy as np
import pytest

from harvest.core.header import Header, InvalidMessage
from harvest.mapping.obstacle_map_builder import ObstacleMapBuilder
from harvest.perception.colour_segmenter import ColourSegmenter
from harvest.perception.rgbd_cloud import rgbd_to_cloud
from harvest.perception.types import Label, RgbdFrame
from harvest.sim.crop_row import CropRowConfig, generate_crop_row
from harvest.sim.rgbd_camera import RgbdCameraConfig, RgbdScene, SimRgbdCamera, platform_camera_pose


@pytest.fixture(scope="module")
def scene():
    row = generate_crop_row(CropRowConfig(n_fruit=4), np.random.default_rng(7))
    return row, RgbdScene(row)


def test_back_projection_matches_noise_free_depth(scene):
    row, rs = scene
    cam = SimRgbdCamera(RgbdCameraConfig(depth_noise=False))
    render = cam.render(rs, platform_camera_pose(0.2), 0, np.random.default_rng(0))
    cloud = rgbd_to_cloud(render.frame)
    assert len(cloud) == int(np.count_nonzero(render.frame.depth > 0))
    # Re-project each point into the camera: it must land on a valid pixel with the same depth.
    cam_T_world = np.linalg.inv(render.frame.camera.world_T_camera)
    pc = cloud.points.astype(float) @ cam_T_world[:3, :3].T + cam_T_world[:3, 3]
    k = render.frame.camera.intrinsic_matrix
    u = np.rint(k[0, 0] * pc[:, 0] / pc[:, 2] + k[0, 2]).astype(int)
    v = np.rint(k[1, 1] * pc[:, 1] / pc[:, 2] + k[1, 2]).astype(int)
    np.testing.assert_allclose(pc[:, 2], render.true_depth[v, u], atol=1e-5)
    # Row-major pixel order, deterministic: the same frame gives the same cloud, point for point.
    assert np.all(np.diff(v * render.frame.camera.width + u) > 0)
    again = rgbd_to_cloud(render.frame)
    assert np.array_equal(again.points, cloud.points) and np.array_equal(again.colours, cloud.colours)
    np.testing.assert_array_equal(cloud.colours, render.frame.colour[v, u])
    np.testing.assert_allclose(cloud.sensor_origin, platform_camera_pose(0.2)[:3, 3])


def test_colour_segmentation_against_truth(scene):
    row, rs = scene
    render = SimRgbdCamera().render(rs, platform_camera_pose(0.2), 0, np.random.default_rng(1))
    cloud = ColourSegmenter().segment(rgbd_to_cloud(render.frame))
    valid = render.frame.depth > 0
    truth = np.bincount(render.true_labels[valid], minlength=5)
    got = np.bincount(cloud.labels, minlength=5)
    for label in (Label.FRUIT, Label.STEM):
        assert abs(int(got[label]) - int(truth[label])) <= 0.03 * truth[label], (label, got, truth)
    assert abs(int(got[Label.WIRE]) - int(truth[Label.WIRE])) <= 0.15 * truth[Label.WIRE]
    visible_fruit = len(np.unique(render.true_instances[valid & (render.true_labels == Label.FRUIT)]))
    assert len(np.unique(cloud.instances[cloud.labels == Label.FRUIT])) == visible_fruit


def test_fitted_primitives_against_truth(scene):
    row, rs = scene
    cam = SimRgbdCamera()
    builder = ObstacleMapBuilder()
    for i, x in enumerate(np.arange(row.x_range[0] - 0.2, row.x_range[1] + 0.3, 0.3)):
        r = cam.render(rs, platform_camera_pose(x), i, np.random.default_rng(i))
        builder.insert(ColourSegmenter().segment(rgbd_to_cloud(r.frame)))
    omap = builder.build(0)
    assert len(omap.fruit) == len(row.fruit)
    assert len(omap.stems) == len(row.stems)
    assert len(omap.octree_bt) > 1000 and omap.octree_bt.startswith(b"# Octomap OcTree binary file")
    for truth in row.fruit:
        err = min(np.linalg.norm(f.centre - truth.centre) for f in omap.fruit)
        assert err < 0.008, f"fruit {truth.instance}: centre error {err:.4f} m"
    for truth in row.stems:
        z = 0.9
        t_xy = np.array([np.interp(z, truth.points[:, 2], truth.points[:, k]) for k in (0, 1)])
        errs = []
        for s in omap.stems:
            p0, p1 = s.points[0], s.points[-1]
            errs.append(np.linalg.norm((p0 + (z - p0[2]) / (p1[2] - p0[2]) * (p1 - p0))[:2] - t_xy))
        assert min(errs) < 0.006, f"stem {truth.instance}: axis error {min(errs):.4f} m"


def test_all_invalid_frame_gives_empty_valid_cloud(scene):
    row, rs = scene
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.0), 0, np.random.default_rng(0))
    empty = RgbdFrame(r.frame.header, r.frame.camera, r.frame.colour, np.zeros_like(r.frame.depth))
    cloud = ColourSegmenter().segment(rgbd_to_cloud(empty))
    assert len(cloud) == 0 and cloud.points.shape == (0, 3)


def test_nan_depth_is_rejected_with_the_count(scene):
    row, rs = scene
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.0), 0, np.random.default_rng(0))
    depth = r.frame.depth.copy()
    depth[:3, :5] = np.nan
    with pytest.raises(InvalidMessage, match=r"RgbdFrame.depth: 15 non-finite"):
        RgbdFrame(Header(0, "cam"), r.frame.camera, r.frame.colour, depth)


def test_mapping_refuses_clouds_not_in_world(scene):
    row, rs = scene
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.0), 0, np.random.default_rng(0))
    cloud = rgbd_to_cloud(r.frame)
    from harvest.perception.types import LabelledCloud
    bad = LabelledCloud(Header(0, "camera"), cloud.points, cloud.colours, cloud.labels, cloud.instances,
                        cloud.sensor_origin)
    with pytest.raises(InvalidMessage, match="frame_id"):
        ObstacleMapBuilder().insert(bad)


def test_leaf_points_never_become_hard_primitives(scene):
    """Leaves are soft obstacles (Bac 2015 §2.2.1): a map from leaf-only clouds has no primitives."""
    row, rs = scene
    r = SimRgbdCamera().render(rs, platform_camera_pose(0.2), 0, np.random.default_rng(0))
    cloud = ColourSegmenter().segment(rgbd_to_cloud(r.frame))
    assert np.count_nonzero(cloud.labels == Label.LEAF) > 500
    leaves = cloud.select(cloud.labels == Label.LEAF)
    builder = ObstacleMapBuilder()
    builder.insert(leaves)
    omap = builder.build(0)
    assert omap.stems == () and omap.wires == () and omap.fruit == ()
