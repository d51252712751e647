"""TSDF integration: agreement with Open3D, batching, surface extraction and input validation."""

from __future__ import annotations

import numpy as np
import pytest

from acevis.core.geometry import CameraIntrinsics, invert, look_at, task_frame_for_bbox
from acevis.core.tsdf import DepthImageError, TSDFVolume


def open3d_reference(depths, intr, poses, T_world_task):
    o3d = pytest.importorskip("open3d", reason="open3d is the reference implementation (installed by setup.sh)")
    vol = o3d.pipelines.integration.UniformTSDFVolume(
        length=0.3, resolution=40, sdf_trunc=4 * 0.3 / 40,
        color_type=o3d.pipelines.integration.TSDFVolumeColorType.NoColor,
        origin=T_world_task[:3, 3].reshape(3, 1),
    )
    pinhole = o3d.camera.PinholeCameraIntrinsic(intr.width, intr.height, intr.fx, intr.fy, intr.cx, intr.cy)
    for d, T in zip(depths, poses, strict=True):
        color = o3d.geometry.Image(np.zeros((intr.height, intr.width, 3), np.uint8))
        rgbd = o3d.geometry.RGBDImage.create_from_color_and_depth(
            color, o3d.geometry.Image(d), depth_scale=1.0, depth_trunc=3.0, convert_rgb_to_intensity=False
        )
        vol.integrate(rgbd, pinhole, invert(T))
    tw = np.asarray(vol.extract_volume_tsdf()).reshape(40, 40, 40, 2)
    # extract_volume_tsdf() is ordered x-major (index = (x * R + y) * R + z), like our [i, j, k]
    return tw[..., 0], tw[..., 1]


def test_matches_open3d_on_observed_voxels(sphere_scene, small_camera):
    center, radius, bbox, render = sphere_scene
    poses = [look_at([0.25, 0.0, 0.30], center), look_at([0.5, 0.3, 0.3], center), look_at([0.5, 0.0, 0.45], center)]
    depths = [render(small_camera, T) for T in poses]
    T_world_task = task_frame_for_bbox(bbox)
    vol = TSDFVolume(T_world_task)
    for d, T in zip(depths, poses, strict=True):
        vol.integrate(d, small_camera, T)
    ref_t, ref_w = open3d_reference(depths, small_camera, poses, T_world_task)
    ours_t, ours_w = vol.tsdf.numpy(), vol.weight.numpy()
    both = (ref_w > 0) & (ours_w > 0)
    assert both.sum() > 5000
    # observed sets agree except at the odd voxel on a projection boundary
    assert np.mean((ref_w > 0) != (ours_w > 0)) < 0.01
    err = np.abs(ours_t[both] - ref_t[both])
    assert np.percentile(err, 99) < 0.02, np.percentile(err, 99)
    assert np.median(err) < 5e-3


def test_batched_equals_sequential(sphere_scene, small_camera):
    center, radius, bbox, render = sphere_scene
    poses = np.stack([look_at([0.25, -0.1, 0.30], center), look_at([0.6, 0.25, 0.35], center)])
    depths = np.stack([render(small_camera, T) for T in poses])
    T = task_frame_for_bbox(bbox)
    seq, bat = TSDFVolume(T), TSDFVolume(T)
    for d, P in zip(depths, poses, strict=True):
        seq.integrate(d, small_camera, P)
    bat.integrate(depths, small_camera, poses)
    np.testing.assert_allclose(seq.tsdf.numpy(), bat.tsdf.numpy(), atol=1e-5)
    np.testing.assert_array_equal(seq.weight.numpy(), bat.weight.numpy())


def test_fusing_single_view_volumes_equals_integrating_the_frames_together(sphere_scene, small_camera):
    center, radius, bbox, render = sphere_scene
    poses = np.stack([look_at([0.25, -0.1, 0.30], center), look_at([0.6, 0.25, 0.35], center),
                      look_at([0.4, 0.4, 0.45], center)])
    depths = np.stack([render(small_camera, T) for T in poses])
    T = task_frame_for_bbox(bbox)
    singles = []
    for d, P in zip(depths, poses, strict=True):
        v = TSDFVolume(T)
        v.integrate(d, small_camera, P)
        singles.append((v.tsdf, v.weight))
    together = TSDFVolume(T)
    together.integrate(depths, small_camera, poses)
    fused = TSDFVolume.fuse(T, singles)
    np.testing.assert_allclose(fused.tsdf.numpy(), together.tsdf.numpy(), atol=1e-5)
    np.testing.assert_array_equal(fused.weight.numpy(), together.weight.numpy())
    assert (fused.weight.numpy() == 0).any() and (fused.tsdf.numpy()[fused.weight.numpy() == 0] == 1).all()
    one = TSDFVolume.fuse(T, singles[:1])
    np.testing.assert_array_equal(one.tsdf.numpy(), singles[0][0].numpy())
    assert one.tsdf is not singles[0][0]
    with pytest.raises(ValueError, match="no grids"):
        TSDFVolume.fuse(T, [])


def test_surface_lies_on_the_sphere(sphere_scene, small_camera):
    center, radius, bbox, render = sphere_scene
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    for T in [look_at([0.25, 0.0, 0.30], center), look_at([0.5, 0.0, 0.45], center)]:
        vol.integrate(render(small_camera, T), small_camera, T)
    snap = vol.snapshot()
    verts, faces = snap.surface_mesh()
    assert len(faces) > 100
    d_sphere = np.abs(np.linalg.norm(verts - center, axis=1) - radius)
    d_plane = np.abs(verts[:, 2])
    on_surface = np.minimum(d_sphere, d_plane) < 0.75 * snap.voxel_size
    assert on_surface.mean() > 0.95
    pts = snap.surface_points()
    assert len(pts) > 100 and np.all(np.isfinite(pts))


def test_unobserved_space_stays_unobserved(sphere_scene, small_camera):
    center, radius, bbox, render = sphere_scene
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    T = look_at([0.25, 0.0, 0.30], center)
    vol.integrate(render(small_camera, T), small_camera, T)
    # the far side of the sphere (+x, below its equator) is hidden from a camera at -x
    far = vol.T_world_task.copy()
    idx = np.floor((center + np.array([radius + 0.01, 0.0, -0.01]) - vol.T_world_task[:3, 3]) / vol.voxel_size).astype(int)
    assert vol.weight[tuple(idx)] == 0
    assert far is not None


@pytest.mark.parametrize(
    "depth, message",
    [
        (np.full((120, 160), np.nan, np.float32), "NaN"),
        (np.zeros((100, 160), np.float32), "shape"),
        (np.zeros((120, 160), np.uint16), "dtype"),
        (-np.ones((120, 160), np.float32), "negative"),
    ],
)
def test_bad_depth_is_rejected_with_a_clear_message(depth, message, small_camera, front_pose):
    vol = TSDFVolume(np.eye(4))
    before = vol.tsdf.clone()
    with pytest.raises(DepthImageError, match=message):
        vol.integrate(depth, small_camera, front_pose)
    assert np.array_equal(before.numpy(), vol.tsdf.numpy())


def test_intrinsics_scaling_keeps_the_field_of_view():
    intr = CameraIntrinsics.from_fov(640, 480, 42.5)
    small = intr.scaled(40, 30)
    assert small.width == 40 and small.height == 30
    assert abs(small.fov_y - intr.fov_y) < 1e-3


# --- the C kernel against the torch integration it replaces -----------------------------------------------

from conftest import KERNELS_OFF  # noqa: E402
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from acevis.core.ckernel import kernels  # noqa: E402

needs_kernel = pytest.mark.skipif(kernels() is None, reason=KERNELS_OFF)


def _both_paths(monkeypatch, T_world_task, frames, intr):
    """The volume after integrating ``frames`` [(depth, pose), ...] with the kernel and with torch."""
    out = []
    for flag in ("1", "0"):
        monkeypatch.setenv("ACEVIS_CKERNEL", flag)
        vol = TSDFVolume(T_world_task)
        for depth, pose in frames:
            vol.integrate(depth, intr, pose)
        out.append(vol)
    monkeypatch.setenv("ACEVIS_CKERNEL", "1")
    return out


@needs_kernel
def test_kernel_integration_equals_the_torch_code(sphere_scene, small_camera, monkeypatch):
    """Weights equal, tsdf within 1e-5 of the truncation (the voxel's camera coordinates are the same
    float32 sums in another order than torch's bmm, whose own order depends on its threads: 2.2e-6
    seen in a fresh clone under load; the hypothesis test below has the same bound)."""
    center, radius, bbox, render = sphere_scene
    poses = np.stack([look_at([0.25, -0.1, 0.30], center), look_at([0.6, 0.25, 0.35], center),
                      look_at([0.4, 0.4, 0.45], center)])
    depths = np.stack([render(small_camera, T) for T in poses])
    T = task_frame_for_bbox(bbox)
    frames = [(depths[0], poses[0]), (depths[1:], poses[1:])]  # one frame, then a batch of two
    k, t = _both_paths(monkeypatch, T, frames, small_camera)
    np.testing.assert_array_equal(k.weight.numpy(), t.weight.numpy())
    np.testing.assert_allclose(k.tsdf.numpy(), t.tsdf.numpy(), atol=1e-5, rtol=0)
    assert k.weight.sum() > 10000


@needs_kernel
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10**6), n=st.integers(1, 3))
def test_kernel_integration_equals_torch_on_random_depth_and_poses(seed, n, monkeypatch):
    """Random depth images (holes, far returns) from random poses around and inside the cube: the
    observed voxels agree except where a voxel projects within float rounding of a pixel border
    (at most 1 in 1000 here), and the tsdf agrees within 1e-5 wherever the weights do."""
    g = np.random.default_rng(seed)
    intr = CameraIntrinsics.from_fov(int(g.integers(8, 40)), int(g.integers(6, 30)), float(g.uniform(30, 90)))
    T_world_task = np.eye(4)
    T_world_task[:3, 3] = g.uniform(-0.5, 0.5, 3)
    centre = T_world_task[:3, 3] + 0.15
    frames = []
    for _ in range(n):
        d = g.normal(size=3)
        eye = centre + d / np.linalg.norm(d) * g.uniform(0.05, 0.8)
        depth = g.uniform(0.0, 1.2, (intr.height, intr.width)).astype(np.float32)
        depth[g.uniform(size=depth.shape) < 0.2] = 0.0
        frames.append((depth, look_at(eye, centre + g.normal(0, 0.05, 3), up=g.normal(size=3))))
    k, t = _both_paths(monkeypatch, T_world_task, frames, intr)
    same = k.weight.numpy() == t.weight.numpy()
    assert same.mean() >= 0.999
    np.testing.assert_allclose(k.tsdf.numpy()[same], t.tsdf.numpy()[same], atol=1e-5, rtol=0)


@pytest.mark.parametrize("flag", ["1", "0"])
def test_depth_checks_and_warnings_are_the_same_with_and_without_the_kernel(flag, small_camera, monkeypatch, caplog):
    import logging

    import acevis.core.tsdf as tsdf_mod
    from acevis.core.tsdf import validate_depth

    monkeypatch.setenv("ACEVIS_CKERNEL", flag)
    monkeypatch.setattr(tsdf_mod, "_warned_depth", set())
    bad = np.zeros((120, 160), np.float32)
    bad[3, 4] = np.inf
    bad[5, 6] = np.nan
    with pytest.raises(DepthImageError, match="2 pixels are NaN or inf"):
        validate_depth(bad, small_camera)
    neg = np.full((120, 160), 0.5, np.float32)
    neg[0, :3] = -0.25
    with pytest.raises(DepthImageError, match=r"3 pixels are negative \(min -0.250 m\)"):
        validate_depth(neg, small_camera)
    with caplog.at_level(logging.WARNING, logger="acevis"):
        validate_depth(np.full((120, 160), 0.5, np.float32), small_camera, "plausible")
        assert not caplog.records
        mm = np.full((2, 120, 160), 500.0, np.float32)
        mm[:, :, :70] = 0.4  # fewer than half the returns: the median is still in millimetres
        validate_depth(mm, small_camera, "mm")
        validate_depth(np.full((120, 160), 0.01, np.float32), small_camera, "tiny")
        validate_depth(np.zeros((120, 160), np.float32), small_camera, "empty")
    msgs = [r.getMessage() for r in caplog.records]
    assert len(msgs) == 2, msgs
    assert "mm: median depth 500 m" in msgs[0] and "millimetres" in msgs[0]
    assert "tiny: median depth 0.01 m is nearer" in msgs[1]
