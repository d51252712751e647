"""NeuS-style depth rendering of an SDF along camera rays (Wang et al. 2021), depth supervision only.

Units are normalised task units (the TSDF cube is [-0.5, 0.5]^3). A ray is ``o + t d`` with ``d`` the
camera-frame pixel direction ``((u - cx) / fx, (v - cy) / fy, 1)`` rotated into the task frame, so
``t`` is the camera z-depth in normalised units (multiply by the cube side for metres; see
:func:`camera_rays_task`).

Opacity follows NeuS's discrete formulation (its Eq. 13): for consecutive samples ``t_i < t_{i+1}``
with SDF values ``s_i, s_{i+1}`` and ``Phi = sigmoid(inv_s * .)``,
``alpha_i = max((Phi(s_i) - Phi(s_{i+1})) / Phi(s_i), 0)``, weights ``w_i = alpha_i prod_{j<i}(1 -
alpha_j)``, depth ``= sum_i w_i (t_i + t_{i+1}) / 2 + (1 - sum_i w_i) t_far`` (a ray that hits nothing
reads as the far end). ``inv_s`` is learnt as NeuS does (``exp(10 * variance)``); the importance
(up-sampling) steps use NeuS's fixed ``inv_s = base * 2^i`` and inverse-CDF sampling.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from acevis.core.geometry import CameraIntrinsics

SdfFn = Callable[[torch.Tensor], torch.Tensor]
"""``sdf_fn(points (B, N, 3)) -> sdf (B, N)``, normalised task units."""


def camera_rays_task(
    T_task_cam: np.ndarray | torch.Tensor,
    intrinsics: CameraIntrinsics,
    size: float,
    pixels: torch.Tensor | None = None,
    device: str | torch.device = "cpu",
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rays of camera(s) ``T_task_cam`` ``(K, 4, 4)`` in normalised task coordinates.

    Returns ``origins (K, P, 3)`` and ``dirs (K, P, 3)`` such that ``o + t d`` is the point at z-depth
    ``t * size`` metres. ``pixels`` ``(K, P, 2)`` float (u, v) selects pixels; default all pixels of
    ``intrinsics`` in row-major order (P = H * W).
    """
    T = torch.as_tensor(np.asarray(T_task_cam) if not torch.is_tensor(T_task_cam) else T_task_cam,
                        dtype=torch.float32, device=device).reshape(-1, 4, 4)
    K = T.shape[0]
    if pixels is None:
        v, u = torch.meshgrid(torch.arange(intrinsics.height, device=device, dtype=torch.float32),
                              torch.arange(intrinsics.width, device=device, dtype=torch.float32), indexing="ij")
        pixels = torch.stack([u.reshape(-1), v.reshape(-1)], -1).expand(K, -1, -1)
    pixels = pixels.to(device=device, dtype=torch.float32)
    dc = torch.stack([(pixels[..., 0] - intrinsics.cx) / intrinsics.fx,
                      (pixels[..., 1] - intrinsics.cy) / intrinsics.fy,
                      torch.ones_like(pixels[..., 0])], -1)  # (K, P, 3) camera frame, z = 1
    d = torch.einsum("kij,kpj->kpi", T[:, :3, :3], dc)
    o = (T[:, None, :3, 3] / size - 0.5).expand_as(d)
    return o.contiguous(), d


def ray_cube_intersect(
    o: torch.Tensor, d: torch.Tensor, lo: float = -0.5, hi: float = 0.5, eps: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Slab test: ``(t_near, t_far, hit)`` ``(...)`` of rays ``o + t d`` with the cube [lo, hi]^3 (t >= 0)."""
    inv = 1.0 / torch.where(d.abs() < eps, torch.full_like(d, eps) * torch.sign(d + 1e-30), d)
    t0 = (lo - o) * inv
    t1 = (hi - o) * inv
    tn = torch.minimum(t0, t1).amax(-1).clamp(min=0.0)
    tf = torch.maximum(t0, t1).amin(-1)
    return tn, tf, tf > tn


def neus_alpha(sdf: torch.Tensor, inv_s: torch.Tensor | float) -> torch.Tensor:
    """Section opacities ``(..., S-1)`` from SDF samples ``(..., S)`` sorted along the ray."""
    cdf = torch.sigmoid(sdf * inv_s)
    prev, nxt = cdf[..., :-1], cdf[..., 1:]
    return ((prev - nxt + 1e-5) / (prev + 1e-5)).clamp(0.0, 1.0)


def alpha_to_weights(alpha: torch.Tensor) -> torch.Tensor:
    """``w_i = alpha_i * prod_{j<i} (1 - alpha_j)`` along the last axis."""
    trans = torch.cumprod(torch.cat([torch.ones_like(alpha[..., :1]), 1.0 - alpha + 1e-7], -1), -1)[..., :-1]
    return alpha * trans


def sample_pdf(bins: torch.Tensor, weights: torch.Tensor, n: int, det: bool = True,
               generator: torch.Generator | None = None) -> torch.Tensor:
    """Inverse-CDF samples ``(..., n)`` from a piecewise-constant pdf: ``weights (..., S-1)`` over the
    sections of ``bins (..., S)`` (NeRF/NeuS ``sample_pdf``)."""
    w = weights + 1e-5
    pdf = w / w.sum(-1, keepdim=True)
    cdf = torch.cat([torch.zeros_like(pdf[..., :1]), torch.cumsum(pdf, -1)], -1)  # (..., S)
    if det:
        u = torch.linspace(0.5 / n, 1.0 - 0.5 / n, n, device=bins.device, dtype=bins.dtype)
        u = u.expand(cdf.shape[:-1] + (n,)).contiguous()
    else:
        u = torch.rand(cdf.shape[:-1] + (n,), device=bins.device, dtype=bins.dtype, generator=generator)
    idx = torch.searchsorted(cdf.contiguous(), u, right=True)
    below = (idx - 1).clamp(min=0)
    above = idx.clamp(max=cdf.shape[-1] - 1)
    cdf_b, cdf_a = cdf.gather(-1, below), cdf.gather(-1, above)
    bin_b, bin_a = bins.gather(-1, below), bins.gather(-1, above)
    denom = torch.where(cdf_a - cdf_b < 1e-5, torch.ones_like(cdf_a), cdf_a - cdf_b)
    return bin_b + (u - cdf_b) / denom * (bin_a - bin_b)


def render_depth(
    sdf_fn: SdfFn,
    o: torch.Tensor,
    d: torch.Tensor,
    near: torch.Tensor,
    far: torch.Tensor,
    inv_s: torch.Tensor | float,
    n_uniform: int = 64,
    n_importance: int = 32,
    n_up_steps: int = 4,
    up_inv_s: float = 64.0,
    perturb: bool = False,
    generator: torch.Generator | None = None,
) -> dict[str, torch.Tensor]:
    """Render expected depth along rays ``o + t d`` for ``t`` in ``[near, far]``.

    o, d: ``(B, R, 3)``; near, far: ``(B, R)``. Returns ``depth (B, R)`` (in t units),
    ``weight_sum (B, R)`` (opacity; ~1 when the ray meets a surface), ``t (B, R, S)`` the samples
    and ``weights (B, R, S-1)``. The up-sampling passes run without gradients; when gradients are
    enabled a final pass re-evaluates ``sdf_fn`` at all ``S = n_uniform + n_up_steps * n_importance``
    samples with them (under ``no_grad`` the up-sampling values are reused).
    """
    B, R = near.shape
    u = torch.linspace(0.0, 1.0, n_uniform, device=o.device, dtype=o.dtype)
    t = near[..., None] + (far - near)[..., None] * u  # (B, R, S0)
    if perturb and n_uniform > 1:
        step = (far - near)[..., None] / (n_uniform - 1)
        jitter = torch.rand(t.shape, device=t.device, dtype=t.dtype, generator=generator) - 0.5
        t = (t + jitter * step).clamp(min=near[..., None], max=far[..., None])
        t, _ = torch.sort(t, -1)

    def eval_sdf(tt: torch.Tensor) -> torch.Tensor:
        pts = o[..., None, :] + tt[..., None] * d[..., None, :]
        return sdf_fn(pts.reshape(B, -1, 3)).reshape(tt.shape)

    if n_up_steps > 0 and n_importance > 0:
        with torch.no_grad():
            sdf = eval_sdf(t)
            for i in range(n_up_steps):
                w = alpha_to_weights(neus_alpha(sdf, up_inv_s * 2**i))
                t_new = sample_pdf(t, w, n_importance, det=not perturb, generator=generator)
                sdf_new = eval_sdf(t_new)
                t = torch.cat([t, t_new], -1)
                sdf = torch.cat([sdf, sdf_new], -1)
                t, order = torch.sort(t, -1)
                sdf = sdf.gather(-1, order)
        if torch.is_grad_enabled():
            sdf = eval_sdf(t)  # the final pass with gradients (the up-sampling ran without)
    else:
        sdf = eval_sdf(t)
    w = alpha_to_weights(neus_alpha(sdf, inv_s))
    mids = 0.5 * (t[..., 1:] + t[..., :-1])
    wsum = w.sum(-1)
    depth = (w * mids).sum(-1) + (1.0 - wsum).clamp(min=0.0) * far
    return {"depth": depth, "weight_sum": wsum, "t": t, "weights": w, "sdf": sdf}


def render_grid_kernel(sdf_grid: torch.Tensor, o: torch.Tensor, d: torch.Tensor, inv_s: float, n_uniform: int,
                       n_importance: int, n_up_steps: int, up_inv_s: float) -> dict[str, torch.Tensor] | None:
    """What ``model.render(planes, o, d, training=False, sdf_fn=grid_sdf_fn(sdf_grid), perturb=False)``
    returns for ``depth``, ``weight_sum`` and ``hit`` (rays ``(1, R, 3)``), each ray rendered in one
    pass of the C kernel (:mod:`acevis.core.ckernel`: the same samples, weights and importance
    sampling, float32; equal to the torch code within float rounding, tested). None where it does not
    apply (autograd, a batch of volumes, not a float32 CPU grid, no compiler)."""
    from acevis.core.ckernel import kernels

    if torch.is_grad_enabled() or sdf_grid.shape[0] != 1 or o.shape[0] != 1 or sdf_grid.dtype != torch.float32 \
            or sdf_grid.device.type != "cpu" or n_uniform + n_up_steps * n_importance > 1024:
        return None
    lib = kernels()
    if lib is None:
        return None
    tn, tf, hit = ray_cube_intersect(o, d)
    far = torch.where(hit, tf, tn + 1e-3)
    oc = o[0].to(torch.float32).contiguous()
    dc = d[0].to(torch.float32).contiguous()
    near_c, far_c = tn[0].contiguous(), far[0].contiguous()
    n = oc.shape[0]
    depth = torch.empty(n, dtype=torch.float32)
    wsum = torch.empty(n, dtype=torch.float32)
    grid = sdf_grid.detach().contiguous()
    lib.neus_render_grid(grid.data_ptr(), grid.shape[-1], oc.data_ptr(), dc.data_ptr(), near_c.data_ptr(),
                         far_c.data_ptr(), n, float(inv_s), n_uniform, n_importance, n_up_steps, float(up_inv_s),
                         depth.data_ptr(), wsum.data_ptr())
    depth = torch.where(hit[0], depth, torch.zeros_like(depth))
    return {"depth": depth[None], "weight_sum": wsum[None], "hit": hit}
