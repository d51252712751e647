"""NeuS depth rendering: known analytic SDFs (sphere, plane) substituted for the geometry decoder
render the right depth within a voxel, in the network's frame and through imagine_depth()."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import render_sphere_on_plane

from acevis.core.geometry import Bbox, CameraIntrinsics, invert, look_at, task_frame_for_bbox
from acevis.core.model import ACENBVModel, ModelConfig
from acevis.core.model.network import grid_sdf_fn
from acevis.core.model.render import camera_rays_task, ray_cube_intersect, render_depth

SIZE = 0.30
VOXEL = SIZE / 40


def sphere_sdf(centre_n: torch.Tensor, radius_n: float):
    def fn(p: torch.Tensor) -> torch.Tensor:
        return (p - centre_n).norm(dim=-1) - radius_n
    return fn


def plane_sdf(z_n: float):
    def fn(p: torch.Tensor) -> torch.Tensor:
        return p[..., 2] - z_n
    return fn


def union(*fns):
    def fn(p):
        return torch.stack([f(p) for f in fns], 0).amin(0)
    return fn


def test_ray_cube_intersect_axis_ray():
    o = torch.tensor([[[0.0, 0.0, 2.0]]])
    d = torch.tensor([[[0.0, 0.0, -1.0]]])
    tn, tf, hit = ray_cube_intersect(o, d)
    assert bool(hit) and abs(float(tn) - 1.5) < 1e-6 and abs(float(tf) - 2.5) < 1e-6
    tn, tf, hit = ray_cube_intersect(torch.tensor([[[2.0, 2.0, 2.0]]]), d)
    assert not bool(hit)


@pytest.mark.parametrize("counts", [(64, 32, 4), (32, 16, 2)], ids=["train-counts", "inference-counts"])
def test_sphere_on_plane_depth_within_a_voxel(counts):
    """Camera 0.45 m from a 4 cm sphere on the table; exact ray casting vs NeuS with the true SDF."""
    centre_w = np.array([0.5, 0.0, 0.04])
    r = 0.04
    bbox = Bbox.from_arrays(centre_w - r, centre_w + r)
    T_world_task = task_frame_for_bbox(bbox)
    intr = CameraIntrinsics.from_fov(40, 30, 42.5)
    T_wc = look_at([0.25, -0.1, 0.40], centre_w)
    truth = render_sphere_on_plane(intr, T_wc, centre_w, r)
    c_n = torch.tensor((centre_w - T_world_task[:3, 3]) / SIZE - 0.5, dtype=torch.float32)
    z_table_n = float((0.0 - T_world_task[2, 3]) / SIZE - 0.5)
    fn = union(sphere_sdf(c_n, r / SIZE), plane_sdf(z_table_n))
    o, d = camera_rays_task(invert(T_world_task) @ T_wc, intr, SIZE)
    tn, tf, hit = ray_cube_intersect(o, d)
    n_u, n_i, n_s = counts
    out = render_depth(fn, o, d, tn, torch.where(hit, tf, tn + 1e-3), inv_s=2000.0, n_uniform=n_u, n_importance=n_i,
                       n_up_steps=n_s)
    depth = (out["depth"] * SIZE).reshape(intr.height, intr.width).numpy()
    # rays whose true hit lies inside the cube
    pts = truth.reshape(-1, 1) * (intr.pixel_rays().reshape(-1, 3) @ T_wc[:3, :3].T) + T_wc[:3, 3]
    pts_t = pts - T_world_task[:3, 3]
    inside = np.all((pts_t > 0.002) & (pts_t < SIZE - 0.002), 1) & (truth.reshape(-1) > 0) & hit.reshape(-1).numpy()
    assert inside.sum() > 400
    err = np.abs(depth.reshape(-1) - truth.reshape(-1))[inside]
    assert np.percentile(err, 95) < VOXEL, np.percentile(err, 95)
    assert np.median(err) < 0.3 * VOXEL


def test_model_render_and_imagine_depth_with_substituted_sdf():
    """The model's render() and imagine_depth() (world frame, metres) with an analytic SDF module
    in place of the geometry decoder; 'grid' mode (cached 40^3 SDF) stays within a voxel of 'exact'."""
    from acevis.core.imagine import SceneFeatures, imagine_depth

    centre_w = np.array([0.45, 0.05, 0.035])
    r = 0.035
    bbox = Bbox.from_arrays(centre_w - r, centre_w + r)
    T_world_task = task_frame_for_bbox(bbox)
    c_n = torch.tensor((centre_w - T_world_task[:3, 3]) / SIZE - 0.5, dtype=torch.float32)
    z_table_n = float((0.0 - T_world_task[2, 3]) / SIZE - 0.5)
    fn = union(sphere_sdf(c_n, r / SIZE), plane_sdf(z_table_n))

    model = ACENBVModel(ModelConfig(init_variance=0.7)).eval()  # inv_s = e^7 ~ 1100
    model.sdf = lambda planes, pts: fn(pts)  # the analytic SDF module replaces the decoder
    feats = SceneFeatures(torch.zeros(1, 3, 32, 40, 40), T_world_task, SIZE)
    intr = CameraIntrinsics.from_fov(640, 480, 42.5).scaled(40, 30)
    views = np.stack([look_at([0.30, 0.05, 0.38], centre_w), look_at([0.55, -0.2, 0.35], centre_w)])
    exact = imagine_depth(model, feats, views, intr, mode="exact")
    grid = imagine_depth(model, feats, views, intr, mode="grid")
    assert exact.shape == grid.shape == (2, 30, 40)
    for k in range(2):
        truth = render_sphere_on_plane(intr, views[k], centre_w, r)
        pts = truth.reshape(-1, 1) * (intr.pixel_rays().reshape(-1, 3) @ views[k][:3, :3].T) + views[k][:3, 3]
        pts_t = pts - T_world_task[:3, 3]
        inside = np.all((pts_t > 0.003) & (pts_t < SIZE - 0.003), 1) & (truth.reshape(-1) > 0)
        e = np.abs(exact[k].reshape(-1) - truth.reshape(-1))[inside]
        assert np.percentile(e, 95) < VOXEL, np.percentile(e, 95)
        g = np.abs(grid[k].reshape(-1) - truth.reshape(-1))[inside]
        assert np.percentile(g, 90) < VOXEL, np.percentile(g, 90)
        # rays that leave the cube without meeting a surface read 0 (no return)
        assert (exact[k].reshape(-1)[~inside & (truth.reshape(-1) == 0)] == 0).all()


def test_grid_sdf_fn_interpolates_linear_field():
    G = 40
    r = (torch.arange(G) + 0.5) / G - 0.5
    zz, yy, xx = torch.meshgrid(r, r, r, indexing="ij")
    field = (0.3 * xx - 0.2 * yy + 0.5 * zz)[None, None]
    p = (torch.rand(1, 500, 3) - 0.5) * 0.9
    got = grid_sdf_fn(field)(p)
    want = 0.3 * p[..., 0] - 0.2 * p[..., 1] + 0.5 * p[..., 2]
    torch.testing.assert_close(got, want, atol=1e-5, rtol=0)


def test_grid_sdf_fn_kernel_equals_grid_sample(monkeypatch):
    from conftest import skip_without_kernels

    skip_without_kernels()
    g = torch.Generator().manual_seed(5)
    field = torch.randn(2, 1, 9, 9, 9, generator=g)
    p = (torch.rand(2, 5000, 3, generator=g) - 0.5) * 1.3  # some outside the cube: the border value
    got = {}
    for flag in ("0", "1"):
        monkeypatch.setenv("ACEVIS_CKERNEL", flag)
        with torch.no_grad():
            got[flag] = grid_sdf_fn(field)(p)
    assert torch.equal(got["0"], got["1"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_render_grid_kernel_equals_the_torch_render(seed):
    """The NeuS render over a cached SDF grid in one C kernel pass per ray against
    ``model.render(..., sdf_fn=grid_sdf_fn(grid))``: depth and opacity within 1e-5 (normalised units),
    the same hits, on smooth random fields (a sphere plus noise) and rays from outside and inside."""
    from conftest import skip_without_kernels

    from acevis.core.model.render import render_grid_kernel

    skip_without_kernels()
    g = torch.Generator().manual_seed(seed)
    G = 24
    r = (torch.arange(G, dtype=torch.float32) + 0.5) / G - 0.5
    zz, yy, xx = torch.meshgrid(r, r, r, indexing="ij")
    field = (torch.sqrt(xx**2 + yy**2 + zz**2) - 0.2 + 0.02 * torch.randn(G, G, G, generator=g))[None, None]
    model = ACENBVModel(ModelConfig()).eval()
    o = ((torch.rand(1, 3000, 3, generator=g) - 0.5) * 2.0).contiguous()
    d = torch.nn.functional.normalize(-o + 0.2 * torch.randn(1, 3000, 3, generator=g), dim=-1)
    c = model.cfg
    with torch.no_grad():
        ref = model.render(torch.zeros(1, 3, 32, 40, 40), o, d, training=False, sdf_fn=grid_sdf_fn(field), perturb=False)
        got = render_grid_kernel(field, o, d, float(model.inv_s), c.n_uniform_infer, c.n_importance_infer,
                                 c.n_up_steps_infer, c.up_sample_inv_s)
    assert got is not None
    assert torch.equal(got["hit"], ref["hit"]) and ref["hit"].float().mean() > 0.3
    torch.testing.assert_close(got["depth"], ref["depth"], atol=1e-5, rtol=0)
    torch.testing.assert_close(got["weight_sum"], ref["weight_sum"], atol=1e-5, rtol=0)


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10**6), n=st.integers(1, 45), counts=st.sampled_from([(32, 16, 1), (16, 8, 3), (9, 0, 0), (5, 3, 2)]))
def test_render_grid_kernel_in_lanes_and_tails_equals_the_torch_render(seed, n, counts):
    """The render kernel runs 8 rays at a time in AVX2 lanes where the CPU has them and the last
    ``n % 8`` one by one: any ray count and sample counts against ``model.render(...,
    sdf_fn=grid_sdf_fn(grid))`` within 2e-5 (the inverse-CDF sampling magnifies float rounding in a
    near-flat pdf: the one-ray-at-a-time loop alone reaches 1.2e-5 on such fields, as before the
    lanes), and every ray within 1e-6 of itself rendered alone (the lanes and the one-by-one loop
    agree but for the lanes' exp, within an ulp of expf)."""
    from conftest import skip_without_kernels

    from acevis.core.model.render import render_grid_kernel

    skip_without_kernels()
    g = torch.Generator().manual_seed(seed)
    G = 16
    r = (torch.arange(G, dtype=torch.float32) + 0.5) / G - 0.5
    zz, yy, xx = torch.meshgrid(r, r, r, indexing="ij")
    field = (torch.sqrt(xx**2 + yy**2 + zz**2) - 0.25 + 0.03 * torch.randn(G, G, G, generator=g))[None, None]
    o = ((torch.rand(1, n, 3, generator=g) - 0.5) * 2.2).contiguous()
    d = torch.nn.functional.normalize(-o + 0.3 * torch.randn(1, n, 3, generator=g), dim=-1)
    n_u, n_i, n_up = counts
    cfg = ModelConfig(n_uniform_infer=n_u, n_importance_infer=n_i, n_up_steps_infer=n_up)
    model = ACENBVModel(cfg).eval()
    with torch.no_grad():
        ref = model.render(torch.zeros(1, 3, 32, 40, 40), o, d, training=False, sdf_fn=grid_sdf_fn(field), perturb=False)
        got = render_grid_kernel(field, o, d, float(model.inv_s), n_u, n_i, n_up, cfg.up_sample_inv_s)
        one = [render_grid_kernel(field, o[:, i : i + 1], d[:, i : i + 1], float(model.inv_s), n_u, n_i, n_up,
                                  cfg.up_sample_inv_s) for i in range(0, n, 7)]
    assert got is not None
    assert torch.equal(got["hit"], ref["hit"])
    torch.testing.assert_close(got["depth"], ref["depth"], atol=2e-5, rtol=0)
    torch.testing.assert_close(got["weight_sum"], ref["weight_sum"], atol=2e-5, rtol=0)
    for i, alone in zip(range(0, n, 7), one, strict=True):
        assert alone is not None
        torch.testing.assert_close(alone["depth"][0, 0], got["depth"][0, i], atol=1e-6, rtol=0)
        torch.testing.assert_close(alone["weight_sum"][0, 0], got["weight_sum"][0, i], atol=1e-6, rtol=0)
