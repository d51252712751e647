"""The ACE-NBV network: shared tri-plane encoder, view-aware grasp decoder, SDF decoder + NeuS depth.

All coordinates inside the network are normalised task coordinates (the TSDF cube is
[-0.5, 0.5]^3, see :mod:`acevis.core.model.encoder`); :mod:`acevis.core.imagine` converts world-frame
queries. A step encodes its TSDF once (:meth:`ACENBVModel.encode`) and then queries grasps for any
number of views x centres and depth for any rays from the same planes.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from acevis.core.model.calibration import QualityCalibration, view_tilt
from acevis.core.model.config import ModelConfig
from acevis.core.model.encoder import TriPlaneEncoder, sample_triplane
from acevis.core.model.grasp_decoder import GraspDecoder
from acevis.core.model.render import SdfFn, ray_cube_intersect, render_depth


class SDFDecoder(nn.Module):
    """MLP(96 -> SDF) with ReLU activations on channels-last ``(B, N, 96)`` features; the output bias
    starts slightly positive (empty space)."""

    def __init__(self, in_dim: int, hidden: int = 64, layers: int = 2) -> None:
        super().__init__()
        dims = [in_dim] + [hidden] * layers
        self.hidden = nn.ModuleList([nn.Linear(a, b) for a, b in zip(dims[:-1], dims[1:], strict=True)])
        self.out = nn.Linear(dims[-1], 1)
        nn.init.constant_(self.out.bias, 0.05)

    def fused_weights(self) -> list[torch.Tensor]:
        """The layers as ``(in + 1, out)`` matrices, the bias as the last row (for inputs with a
        trailing column of ones: one matmul per layer, no bias copy); kept while no parameter changed."""
        key = tuple((q.data_ptr(), q._version, q.dtype, q.device) for q in self.parameters())
        cached = self.__dict__.get("_fused_weights_cache")
        if cached is None or cached[0] != key:
            layers = cast(list[nn.Linear], list(self.hidden)) + [self.out]
            cached = (key, [torch.cat([lin.weight, lin.bias[:, None]], 1).t().detach().contiguous() for lin in layers])
            self.__dict__["_fused_weights_cache"] = cached
        return cast(list[torch.Tensor], cached[1])

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        """``f (B, N, D)`` -> sdf ``(B, N)``."""
        inplace = not torch.is_grad_enabled()  # the same values; no second pass over each activation
        for lin in cast(list[nn.Linear], list(self.hidden)):
            f = F.relu(lin(f), inplace=inplace)
        return self.out(f)[..., 0]


class ACENBVModel(nn.Module):
    """Encoder -> tri-plane ``C (B, 3, 32, R, R)`` shared by the grasp decoder and the SDF decoder."""

    def __init__(self, cfg: ModelConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg or ModelConfig()
        c = self.cfg
        self.encoder = TriPlaneEncoder(c.feat_dim, c.unet_depth, c.unet_base)
        self.grasp_decoder = GraspDecoder(c)
        if c.use_nvs:
            self.sdf_decoder: SDFDecoder | None = SDFDecoder(c.point_dim, c.sdf_hidden, c.sdf_layers)
            self.variance = nn.Parameter(torch.tensor(float(c.init_variance)))
        else:
            self.sdf_decoder = None
            self.register_parameter("variance", None)
        self.calibration = QualityCalibration()
        """Raw logit -> success probability (identity until ``acevis calibrate`` fits one)."""

    # -- encoding -------------------------------------------------------------------------------
    def encode(self, grid: torch.Tensor) -> torch.Tensor:
        """``grid (B, 1, R, R, R)`` (TSDFVolume.network_input() stacked) -> planes ``(B, 3, C, R, R)``."""
        R = self.cfg.resolution
        if tuple(grid.shape[-3:]) != (R, R, R):
            raise ValueError(f"ACENBVModel.encode: grid {tuple(grid.shape)} does not match resolution {R}")
        return self.encoder(grid)

    # -- grasps ---------------------------------------------------------------------------------
    def predict_grasps(self, planes: torch.Tensor, centres: torch.Tensor, views: torch.Tensor) -> dict[str, torch.Tensor]:
        """Grasp affordances at ``centres (B, M, 3)`` for grasp views ``views (B, M, 3)`` (unit approach
        directions), both normalised task frame. Returns ``q_logit, quality_raw (B, M)`` (the
        head's sigmoid), ``quality (B, M)`` (calibrated by :attr:`calibration`; in training mode
        the raw one), ``rot (B, M, 2)`` = (cos 2a, sin 2a), ``angle (B, M)`` in (-pi/2, pi/2],
        ``width (B, M)`` metres."""
        out = self.grasp_decoder(planes, centres, views)
        out["quality_raw"] = torch.sigmoid(out["q_logit"])
        cal = self.calibration
        out["quality"] = out["quality_raw"] if (self.training or cal.is_identity) \
            else cal.apply(out["q_logit"], view_tilt(views) if cal.has_view_term else None)
        out["angle"] = 0.5 * torch.atan2(out["rot"][..., 1], out["rot"][..., 0])
        return out

    # -- geometry -------------------------------------------------------------------------------
    @property
    def inv_s(self) -> torch.Tensor:
        """NeuS's learnt sharpness ``exp(10 * variance)`` (clamped to [1, 1e5])."""
        if self.variance is None:
            raise RuntimeError("this model was built with use_nvs=False: it has no depth branch")
        return torch.exp(self.variance * 10.0).clamp(1.0, 1e5)

    def sdf(self, planes: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """SDF ``(B, N)`` (normalised units, positive outside) at ``points (B, N, 3)``."""
        if self.sdf_decoder is None:
            raise RuntimeError("this model was built with use_nvs=False: it has no geometry decoder")
        B, N = points.shape[:2]
        return self.sdf_decoder(sample_triplane(planes, points).reshape(B, N, -1))

    def sdf_grid(self, planes: torch.Tensor, resolution: int | None = None) -> torch.Tensor:
        """SDF at the centres of a ``G^3`` grid over the cube: ``(B, 1, G, G, G)`` indexed ``[z, y, x]``
        (grid_sample's (D, H, W) order, for fast approximate rendering with :func:`grid_sdf_fn`)."""
        G = int(resolution or self.cfg.resolution)
        r = (torch.arange(G, device=planes.device, dtype=planes.dtype) + 0.5) / G - 0.5
        zz, yy, xx = torch.meshgrid(r, r, r, indexing="ij")
        pts = torch.stack([xx, yy, zz], -1).reshape(1, -1, 3)
        B = planes.shape[0]
        own_sdf = "sdf" not in vars(self) and type(self).sdf is ACENBVModel.sdf  # not substituted (tests)
        fast = self._sdf_grid_kernel(planes, pts[0].contiguous()) if own_sdf and not torch.is_grad_enabled() else None
        if fast is not None:
            return fast.reshape(B, 1, G, G, G)
        pts = pts.expand(B, -1, -1)
        step = 8192 if not torch.is_grad_enabled() else pts.shape[1]  # slices stay in cache
        out = torch.cat([self.sdf(planes, pts[:, i : i + step].contiguous()) for i in range(0, pts.shape[1], step)], 1)
        return out.reshape(B, 1, G, G, G)

    def _sdf_grid_kernel(self, planes: torch.Tensor, pts: torch.Tensor, step: int = 2048) -> torch.Tensor | None:
        """:meth:`sdf` at ``pts (N, 3)`` on every volume without autograd: ``(B, N)``, the features written
        by the C kernel (:mod:`acevis.core.ckernel`, sample_triplane's values) straight into rows with
        a column of ones and each layer one matmul into preallocated activations
        (:meth:`SDFDecoder.fused_weights`), ``step`` points at a time (they stay in cache). The torch
        code's values within float rounding (tested). None where it does not apply (no geometry
        decoder, not float32 on the CPU, no compiler)."""
        from acevis.core.ckernel import kernels
        from acevis.core.model.encoder import plane_table

        dec = self.sdf_decoder
        if dec is None or planes.dtype != torch.float32 or planes.device.type != "cpu" or pts.dtype != torch.float32 \
                or planes.shape[2] > 256:
            return None
        lib = kernels()
        if lib is None:
            return None
        B, _, C, R, _ = planes.shape
        D, N = 3 * C, pts.shape[0]
        ws = dec.fused_weights()
        widths = [w.shape[1] for w in ws]
        step = max(1, min(step, N))
        x = torch.empty(step, D + 1)
        x[:, D] = 1.0
        acts = [torch.empty(step, w + 1) for w in widths[:-1]]
        for a in acts:
            a[:, -1] = 1.0
        out = torch.empty(B, N)
        table = plane_table(planes).detach().contiguous()
        per_volume = 3 * (R + 1) ** 2 * C * table.element_size()
        for b in range(B):
            for i in range(0, N, step):
                n = min(step, N - i)
                lib.triplane_rows(table.data_ptr() + b * per_volume, R, C, pts[i:].data_ptr(), n, x.data_ptr(), D + 1)
                h = x[:n]
                for w, a in zip(ws[:-1], acts, strict=True):
                    torch.mm(h, w, out=a[:n, :-1]).relu_()
                    h = a[:n]
                torch.mm(h, ws[-1], out=out[b, i : i + n, None])
        return out

    def render(
        self,
        planes: torch.Tensor,
        o: torch.Tensor,
        d: torch.Tensor,
        near: torch.Tensor | None = None,
        far: torch.Tensor | None = None,
        training: bool = True,
        sdf_fn: SdfFn | None = None,
        perturb: bool | None = None,
        generator: torch.Generator | None = None,
    ) -> dict[str, torch.Tensor]:
        """NeuS depth along rays ``o + t d`` (``(B, R, 3)``, normalised task frame; ``t`` = z-depth in
        normalised units when ``d`` has camera z = 1). ``near``/``far`` ``(B, R)`` default to the
        ray's entry/exit of the cube; rays that miss it get ``hit = False``, depth 0. ``training``
        picks the training or inference sample counts of the config. ``sdf_fn`` replaces the
        geometry decoder (e.g. a cached grid, or an analytic SDF in tests)."""
        c = self.cfg
        tn, tf, hit = ray_cube_intersect(o, d)
        near = tn if near is None else near
        far = tf if far is None else far
        far = torch.where(hit, far, near + 1e-3)
        fn = sdf_fn if sdf_fn is not None else (lambda p: self.sdf(planes, p))
        n_u, n_i, n_s = ((c.n_uniform_train, c.n_importance_train, c.n_up_steps_train) if training
                         else (c.n_uniform_infer, c.n_importance_infer, c.n_up_steps_infer))
        perturb = training if perturb is None else perturb
        R = o.shape[1]
        step = R if torch.is_grad_enabled() else 2048  # inference: ray slices that stay in cache
        parts = [render_depth(fn, o[:, i : i + step], d[:, i : i + step], near[:, i : i + step], far[:, i : i + step],
                              self.inv_s, n_u, n_i, n_s, c.up_sample_inv_s, perturb=perturb, generator=generator)
                 for i in range(0, R, step)]
        out = parts[0] if len(parts) == 1 else {k: torch.cat([p[k] for p in parts], 1) for k in parts[0]}
        out["hit"] = hit
        out["depth"] = torch.where(hit, out["depth"], torch.zeros_like(out["depth"]))
        return out

    def count_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def grid_sdf_fn(sdf_grid: torch.Tensor) -> SdfFn:
    """An ``sdf_fn`` that trilinearly interpolates a cached ``(B, 1, G, G, G)`` SDF grid indexed
    ``[z, y, x]`` (from :meth:`ACENBVModel.sdf_grid`); points outside the cube take the border value."""
    B = sdf_grid.shape[0]
    from acevis.core.ckernel import kernels

    lib = kernels() if sdf_grid.device.type == "cpu" and sdf_grid.dtype == torch.float32 else None
    grid_c = sdf_grid.detach().contiguous() if lib is not None else sdf_grid

    def fn(points: torch.Tensor) -> torch.Tensor:
        if lib is not None and points.dtype == torch.float32 and points.device.type == "cpu" and not (
                torch.is_grad_enabled() and (sdf_grid.requires_grad or points.requires_grad)):
            # the same bilinear border sampling in the C kernel (acevis.core.ckernel): grid_sample's
            # float32 arithmetic, without its per-call setup (about 4x faster for the depth render)
            pts = points.reshape(B, -1, 3).contiguous()
            out = torch.empty(pts.shape[:2], dtype=torch.float32)
            lib.grid_sample_border(grid_c.data_ptr(), B, grid_c.shape[-1], pts.data_ptr(), pts.shape[1], out.data_ptr())
            return out
        g = (points * 2.0).reshape(B, 1, 1, -1, 3)  # grid_sample reads (x -> W, y -> H, z -> D)
        return F.grid_sample(sdf_grid, g, mode="bilinear", padding_mode="border", align_corners=False).reshape(B, -1)

    return fn


def model_flops(cfg: ModelConfig, n_grasps: int, n_depth_points: int = 0, n_encode: int = 0) -> float:
    """Multiply-adds x 2 of the dense layers for ``n_grasps`` grasp queries, ``n_depth_points`` SDF
    evaluations and ``n_encode`` encodings (bilinear sampling counted as 4 x 2 flops per channel and
    plane). An estimate for GFLOP/s reports, not a profiler."""
    H = cfg.grasp_hidden
    grasp_mac = cfg.grasp_in_dim * H + cfg.grasp_blocks * 2 * H * H + H * 4
    n_pts = (cfg.n_ray + 9) if cfg.use_geo_ray else 1
    samp = 2 * 4 * cfg.point_dim
    grasp = n_grasps * (2 * grasp_mac + n_pts * samp)
    dims = [cfg.point_dim] + [cfg.sdf_hidden] * cfg.sdf_layers + [1]
    sdf_mac = sum(a * b for a, b in zip(dims[:-1], dims[1:], strict=True))
    depth = n_depth_points * (2 * sdf_mac + samp)
    R, C, b = cfg.resolution, cfg.feat_dim, cfg.unet_base
    enc = 2 * 27 * C * R**3
    hw, cin = R * R, C
    widths = [b * 2**i for i in range(cfg.unet_depth)]
    for i, w in enumerate(widths):
        enc += 3 * 2 * 9 * (cin * w + w * w) * hw / 4**i
        cin = w
    for i, w in reversed(list(enumerate(widths[:-1]))):
        enc += 3 * 2 * (4 * cin * w + 9 * (2 * w * w + w * w)) * hw / 4**i
        cin = w
    enc += 3 * 2 * cin * C * hw
    return float(grasp + depth + n_encode * enc)


__all__ = ["ACENBVModel", "SDFDecoder", "grid_sdf_fn", "model_flops"]
