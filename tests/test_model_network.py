"""The ACE-NBV network: shapes of batched views x centres, the decoder's geometry, the ablation
switches and that the loss reaches every branch."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.grasp import reference_axes, rotation_from_view_angle
from acevis.core.model import ACENBVModel, ModelConfig
from acevis.core.model.grasp_decoder import grasp_query_points, reference_axes_torch
from acevis.core.model.render import camera_rays_task
from acevis.train.losses import LossWeights, depth_loss, grasp_losses, total_loss


@pytest.fixture(scope="module")
def model() -> ACENBVModel:
    torch.manual_seed(0)
    return ACENBVModel().eval()


def _grid(seed: int = 0, B: int = 1) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(B, 1, 40, 40, 40, generator=g)
    return torch.where(x > 0.8, x, torch.zeros_like(x))


def test_decoder_input_is_963_and_ablation_99():
    assert ModelConfig().grasp_in_dim == 963
    assert ModelConfig().n_ray == 8
    assert ModelConfig(use_geo_ray=False).grasp_in_dim == 99
    m = ACENBVModel(ModelConfig(use_geo_ray=False))
    assert m.grasp_decoder.fc_in.in_features == 99


def test_output_shapes_for_views_x_centres(model):
    planes = model.encode(_grid(B=2))
    assert planes.shape == (2, 3, 32, 40, 40)
    K, N = 5, 37
    c = torch.rand(2, N, 3) - 0.5
    v = torch.nn.functional.normalize(torch.randn(2, K, 3), dim=-1)
    cc = c[:, None].expand(2, K, N, 3).reshape(2, K * N, 3)
    vv = v[:, :, None].expand(2, K, N, 3).reshape(2, K * N, 3)
    with torch.no_grad():
        out = model.predict_grasps(planes, cc, vv)
    assert out["quality"].shape == (2, K * N)
    assert out["rot"].shape == (2, K * N, 2)
    assert out["width"].shape == (2, K * N)
    assert torch.all((out["quality"] >= 0) & (out["quality"] <= 1))
    assert torch.all((out["width"] >= 0) & (out["width"] <= 0.08))
    np.testing.assert_allclose(out["rot"].norm(dim=-1).numpy(), 1.0, atol=1e-5)
    assert torch.all(out["angle"].abs() <= np.pi / 2 + 1e-6)


def test_batched_views_equal_one_at_a_time(model):
    planes = model.encode(_grid(1))
    N = 64
    c = torch.rand(1, N, 3) - 0.5
    views = torch.nn.functional.normalize(torch.tensor([[0.0, 0.0, -1.0], [0.5, 0.1, -0.8], [-0.3, 0.6, -0.7]]), dim=-1)
    with torch.no_grad():
        batched = model.predict_grasps(planes, c.expand(3, N, 3).reshape(1, -1, 3),
                                       views[:, None].expand(3, N, 3).reshape(1, -1, 3))
        for k in range(3):
            one = model.predict_grasps(planes, c, views[k].expand(1, N, 3))
            np.testing.assert_allclose(batched["q_logit"][0, k * N : (k + 1) * N].numpy(), one["q_logit"][0].numpy(), atol=1e-4)
            np.testing.assert_allclose(batched["rot"][0, k * N : (k + 1) * N].numpy(), one["rot"][0].numpy(), atol=1e-4)


def test_triplane_sampling_equals_grid_sample_values_and_gradients():
    """sample_triplane (embedding-bag bilinear) is F.grid_sample's bilinear/border/align_corners=False
    sampling of each plane, points inside and outside the cube, and so are the plane gradients."""
    from acevis.core.model.encoder import sample_triplane

    g = torch.Generator().manual_seed(3)
    B, C, R, N = 2, 8, 12, 700
    planes = torch.randn(B, 3, C, R, R, generator=g, requires_grad=True)
    pts = (torch.rand(B, N, 3, generator=g) - 0.5) * 1.3  # some beyond the border
    pts[0, :4] = torch.tensor([[-0.5, -0.5, -0.5], [0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [0.49, -0.49, 0.2]])
    ours = sample_triplane(planes, pts)  # (B, N, 3, C)
    assert ours.shape == (B, N, 3, C)
    ref = []
    for p, (r, c) in enumerate([(0, 1), (0, 2), (1, 2)]):
        grid = torch.stack([pts[..., c], pts[..., r]], -1)[:, None] * 2.0  # x -> columns, y -> rows
        ref.append(torch.nn.functional.grid_sample(planes[:, p], grid, mode="bilinear", padding_mode="border",
                                                   align_corners=False)[:, :, 0].transpose(1, 2))
    ref_t = torch.stack(ref, 2)
    np.testing.assert_allclose(ours.detach().numpy(), ref_t.detach().numpy(), atol=2e-5)
    w = torch.randn(B, N, 3, C, generator=g)
    (g_ours,) = torch.autograd.grad((ours * w).sum(), planes)
    (g_ref,) = torch.autograd.grad((ref_t * w).sum(), planes)
    np.testing.assert_allclose(g_ours.numpy(), g_ref.numpy(), atol=1e-4)


def test_triplane_sampling_backward_passes_gradcheck_for_planes_and_points():
    """The sparse-matmul backward of the tri-plane sampling (planes) and the bilinear weights'
    gradient (points) against finite differences, in float64."""
    from acevis.core.model.encoder import sample_triplane

    g = torch.Generator().manual_seed(5)
    planes = torch.randn(2, 3, 4, 6, 6, generator=g, dtype=torch.float64, requires_grad=True)
    pts = ((torch.rand(2, 9, 3, generator=g, dtype=torch.float64) - 0.5) * 0.9).requires_grad_(True)
    assert torch.autograd.gradcheck(sample_triplane, (planes, pts))


def test_axis_means_equal_torch_means_with_their_gradients():
    """The encoder's fused plane means: values and gradients of f.mean(4), f.mean(3), f.mean(2),
    also when only some of the planes are used."""
    from acevis.core.model.encoder import axis_means

    g = torch.Generator().manual_seed(6)
    f = torch.randn(2, 3, 4, 5, 6, generator=g, dtype=torch.float64, requires_grad=True)
    ours, ref = axis_means(f), (f.mean(4), f.mean(3), f.mean(2))
    for a, b in zip(ours, ref, strict=True):
        assert a.shape == b.shape and torch.equal(a, b)
    w = [torch.randn(t.shape, generator=g, dtype=torch.float64) for t in ref]
    (g_ours,) = torch.autograd.grad(sum((a * b).sum() for a, b in zip(ours, w, strict=True)), f)
    (g_ref,) = torch.autograd.grad(sum((a * b).sum() for a, b in zip(ref, w, strict=True)), f)
    torch.testing.assert_close(g_ours, g_ref)
    (g_one,) = torch.autograd.grad((axis_means(f)[1] * w[1]).sum(), f)
    (g_one_ref,) = torch.autograd.grad((f.mean(3) * w[1]).sum(), f)
    torch.testing.assert_close(g_one, g_one_ref)
    assert torch.autograd.gradcheck(axis_means, (f,))


def test_reference_axes_match_core_grasp():
    v = np.random.default_rng(0).normal(size=(200, 3))
    v[:5] = [[1, 0, 0], [0, 0, -1], [0.95, 0.1, -0.2], [0, 1, 0], [-1, 0, 0]]
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    x0, y0 = reference_axes(v)
    x0t, y0t = reference_axes_torch(torch.as_tensor(v))
    np.testing.assert_allclose(x0t.numpy(), x0, atol=1e-9)
    np.testing.assert_allclose(y0t.numpy(), y0, atol=1e-9)


def test_query_points_ray_step_and_view_aligned_cuboid():
    cfg = ModelConfig()
    c = torch.tensor([[[0.05, -0.1, 0.0]]])
    v = torch.nn.functional.normalize(torch.tensor([[[0.3, -0.2, -0.9]]]), dim=-1)
    pts = grasp_query_points(c, v, cfg)[0, 0]  # (P, 3)
    assert pts.shape == (cfg.n_ray + 9, 3)
    ray = pts[: cfg.n_ray]
    steps = ray[1:] - ray[:-1]
    np.testing.assert_allclose(steps.norm(dim=-1).numpy(), 0.1, atol=1e-6)
    np.testing.assert_allclose(torch.nn.functional.normalize(steps, dim=-1).numpy(), v[0].expand(cfg.n_ray - 1, 3).numpy(), atol=1e-6)
    assert torch.allclose(pts[-1], c[0, 0])
    verts = pts[cfg.n_ray : cfg.n_ray + 8] - c[0, 0]
    # a cube of side 0.25 whose axes are (x0, y0, v): coordinates +-0.125 in that frame
    x0, y0 = reference_axes_torch(v[0, 0])
    frame = torch.stack([x0, y0, v[0, 0]], 1)
    local = verts @ frame
    np.testing.assert_allclose(local.abs().numpy(), 0.125, atol=1e-6)


def test_grasp_rotation_from_prediction_has_view_as_approach(model):
    from acevis.core.imagine import encode_volume, predict_grasps_world
    from acevis.core.tsdf import TSDFVolume

    vol = TSDFVolume(np.eye(4))
    feats = encode_volume(model, vol)
    v = np.array([[0.2, 0.1, -0.97], [0, 0, -1.0]])
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    g = predict_grasps_world(model, feats, np.full((10, 3), 0.15), v)
    R = g["rotations"]
    assert R.shape == (2, 10, 3, 3)
    np.testing.assert_allclose(R[..., :, 2], np.broadcast_to(v[:, None], (2, 10, 3)), atol=1e-9)
    np.testing.assert_allclose(R, rotation_from_view_angle(np.broadcast_to(v[:, None], (2, 10, 3)), g["angle"]), atol=1e-9)


def test_gradients_reach_every_branch():
    torch.manual_seed(1)
    m = ACENBVModel(ModelConfig(n_uniform_train=16, n_importance_train=8, n_up_steps_train=1)).train()
    planes = m.encode(_grid(2, B=2))
    G = 8
    c = torch.rand(2, G, 3) * 0.4 - 0.2
    v = torch.nn.functional.normalize(torch.randn(2, G, 3), dim=-1)
    pred = m.predict_grasps(planes, c, v)
    lab = torch.tensor([[1, 0] * 4] * 2, dtype=torch.float32)
    terms = grasp_losses(pred, lab, torch.rand(2, G), torch.rand(2, G) * 0.08, torch.ones(2, G, dtype=torch.bool))
    T = np.eye(4)
    T[:3, 3] = [0.15, 0.15, 0.6]
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    from acevis.core.geometry import CameraIntrinsics

    o, d = camera_rays_task(np.stack([T, T]), CameraIntrinsics.from_fov(8, 6, 40.0), 0.30)
    r = m.render(planes, o, d, training=True)
    terms["depth"] = depth_loss(r["depth"], torch.full_like(r["depth"], 1.5), torch.ones_like(r["depth"], dtype=torch.bool))
    total_loss(terms, LossWeights()).backward()
    branches = {
        "encoder.conv_in": m.encoder.conv_in.weight, "encoder.unet": m.encoder.unet.down[0].c1.weight,
        "grasp_decoder.fc_in": m.grasp_decoder.fc_in.weight, "grasp_decoder.fc_out": m.grasp_decoder.fc_out.weight,
        "sdf_decoder": m.sdf_decoder.hidden[0].weight, "variance": m.variance,
    }
    for name, p in branches.items():
        assert p.grad is not None and float(p.grad.abs().sum()) > 0, f"no gradient reaches {name}"


def test_use_nvs_false_has_no_depth_branch():
    m = ACENBVModel(ModelConfig(use_nvs=False))
    assert m.sdf_decoder is None and m.variance is None
    with pytest.raises(RuntimeError, match="use_nvs=False"):
        m.sdf(torch.zeros(1, 3, 32, 40, 40), torch.zeros(1, 4, 3))


def test_triplane_sampling_kernel_equals_the_embedding_bag(monkeypatch):
    """:func:`sample_triplane` and its max-pool in the C kernel against the torch code: bit for bit,
    points inside and outside the cube (border), several volumes."""
    from conftest import skip_without_kernels

    from acevis.core.model.encoder import sample_triplane, sample_triplane_max

    skip_without_kernels()
    g = torch.Generator().manual_seed(3)
    planes = torch.randn(2, 3, 32, 12, 12, generator=g)
    pts = (torch.rand(2, 4000, 3, generator=g) - 0.5) * 1.3
    out = {}
    with torch.no_grad():
        for flag in ("0", "1"):
            monkeypatch.setenv("ACEVIS_CKERNEL", flag)
            out[flag] = (sample_triplane(planes, pts), sample_triplane_max(planes, pts, 8))
    assert torch.equal(out["0"][0], out["1"][0])
    assert torch.equal(out["0"][1], out["1"][1])
    assert out["1"][1].shape == (2, 500, 96)
    planes.requires_grad_(True)  # with autograd the torch code runs (the kernel has no backward)
    sample_triplane(planes, pts).sum().backward()
    assert planes.grad is not None and planes.grad.abs().sum() > 0


from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10**6), B=st.integers(1, 2), M=st.integers(1, 40), chunk=st.sampled_from([None, 1, 7, 16]))
def test_fused_grasp_features_kernel_equals_the_torch_decoder(seed, B, M, chunk, monkeypatch):
    """The grasp decoder without autograd with its features in the C kernel (C_ray's max-pool, C_geo's
    cuboid and the centre written straight into fc_in's rows, one matmul) against the torch code
    (ACEVIS_CKERNEL=0: the points, embedding-bag samples and block-wise fc_in): the input rows and
    the outputs within 1e-5, for random planes and weights (nn.Linear's init scale), several volumes, centres in and outside
    the cube, views near +-x (the other reference axis) and slices of any size."""
    from conftest import skip_without_kernels

    from acevis.core.model.encoder import plane_table

    skip_without_kernels()
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    cfg = ModelConfig(resolution=12)
    dec = ACENBVModel(cfg).grasp_decoder.eval()
    for lin in dec.blocks1:  # zero at init: random at the scale of the others, so every block counts
        lin.reset_parameters()
    planes = torch.randn(B, 3, cfg.feat_dim, 12, 12, generator=g)
    centres = (torch.rand(B, M, 3, generator=g) - 0.5) * 1.2
    views = torch.randn(B, M, 3, generator=g)
    views[:, ::3] = torch.tensor([1.0, 0.05, -0.1]) * torch.sign(torch.randn(B, 1, 1, generator=g))
    out = {}
    with torch.no_grad():
        for flag in ("0", "1"):
            monkeypatch.setenv("ACEVIS_CKERNEL", flag)
            out[flag] = dec(planes, centres, views, chunk=chunk)
        ref_rows = torch.cat(dec.features(planes, centres, views), -1)
        from acevis.core.ckernel import kernels

        lib = kernels()
        assert lib is not None
        tab, cen, vie = plane_table(planes).contiguous(), centres.contiguous(), views.contiguous()
        rows = torch.empty(B, M, cfg.grasp_in_dim)
        per_volume = 3 * 13 * 13 * cfg.feat_dim * 4
        for b in range(B):
            lib.grasp_features(tab.data_ptr() + b * per_volume, 12, cfg.feat_dim, cen[b].data_ptr(), vie[b].data_ptr(),
                               M, cfg.n_ray, cfg.ray_t_min, cfg.ray_step, 0.5 * cfg.cuboid_side, rows[b].data_ptr(),
                               cfg.grasp_in_dim)
        raw = dec._trunk(dec.features(planes, centres, views))
    torch.testing.assert_close(rows, ref_rows, atol=1e-5, rtol=1e-5)
    for k in ("q_logit", "width"):
        torch.testing.assert_close(out["1"][k], out["0"][k], atol=1e-5, rtol=1e-5, msg=k)
    # rot is the unit (cos 2a, sin 2a) of the raw pair: compare the pair (a short one turns a rounding
    # difference into a larger angle)
    norm = raw[..., 1:3].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(out["1"]["rot"] * norm, out["0"]["rot"] * norm, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize("flag", ["0", "1"])
def test_a_single_query_leaves_the_weights_alone(flag, monkeypatch):
    """One grasp query without autograd (``rescore`` of one grasp): fc_in's bias expanded to one row
    is contiguous, and the in-place trunk once accumulated into it."""
    monkeypatch.setenv("ACEVIS_CKERNEL", flag)
    torch.manual_seed(0)
    m = ACENBVModel().eval()
    before = {k: v.clone() for k, v in m.state_dict().items()}
    with torch.no_grad():
        planes = m.encode(_grid())
        first = m.predict_grasps(planes, torch.zeros(1, 1, 3), torch.tensor([[[0.0, 0.0, -1.0]]]))["q_logit"]
        again = m.predict_grasps(planes, torch.zeros(1, 1, 3), torch.tensor([[[0.0, 0.0, -1.0]]]))["q_logit"]
    assert all(torch.equal(before[k], v) for k, v in m.state_dict().items())
    assert torch.equal(first, again)


@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 10**6), B=st.integers(1, 2), N=st.integers(1, 50), step=st.sampled_from([1, 7, 2048]))
def test_sdf_kernel_path_equals_the_torch_sdf(seed, B, N, step, monkeypatch):
    """The geometry decoder without autograd with the tri-plane features written by the C kernel into
    rows with a column of ones and one matmul per layer (ACENBVModel._sdf_grid_kernel, what sdf_grid
    runs) against ``model.sdf`` on the torch code (ACEVIS_CKERNEL=0) within 1e-5: random planes and
    weights, several volumes, points in and outside the cube, slices of any size; sdf_grid likewise."""
    from conftest import skip_without_kernels

    skip_without_kernels()
    g = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    m = ACENBVModel(ModelConfig(resolution=8)).eval()
    planes = torch.randn(B, 3, m.cfg.feat_dim, 8, 8, generator=g)
    pts = ((torch.rand(N, 3, generator=g) - 0.5) * 1.3).contiguous()
    with torch.no_grad():
        monkeypatch.setenv("ACEVIS_CKERNEL", "0")
        ref = m.sdf(planes, pts.expand(B, -1, -1).contiguous())
        ref_grid = m.sdf_grid(planes, 5)
        monkeypatch.setenv("ACEVIS_CKERNEL", "1")
        got = m._sdf_grid_kernel(planes, pts, step)
        got_grid = m.sdf_grid(planes, 5)
    assert got is not None
    torch.testing.assert_close(got, ref, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(got_grid, ref_grid, atol=1e-5, rtol=1e-5)
