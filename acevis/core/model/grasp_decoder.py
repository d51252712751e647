"""The view-aware grasp decoder f_G(G_v, C_ray, C_geo) of ACE-NBV (paper Sec. 4.1, App. B).

For a grasp centre ``p`` and a grasp view ``v`` (unit approach direction, task frame) the decoder
reads the tri-plane at

* ``n_ray`` points ``p + t v`` on the approach ray, ``t`` from ``ray_t_min`` to ``ray_t_max`` in steps
  of ``ray_step`` (normalised units; negative t = towards the hand), max-pooled into C_ray (96);
* the 8 vertices of a cube of side ``cuboid_side`` centred on ``p`` and aligned with the view frame
  ``(x0, y0, v)`` of :func:`acevis.core.grasp.reference_axes`, plus ``p`` itself: C_geo (9 x 96);

and maps ``[v, C_ray, C_geo]`` (3 + 96 + 864 = 963) through a residual MLP (``fc_in`` then
``grasp_blocks`` residual blocks) to a quality logit, the in-plane rotation as the unit vector
``(cos 2a, sin 2a)`` (``a`` and ``a + pi``, the same Panda grasp, have the same target: the
half-turn symmetry is built in) and the opening width in ``[0, w_max]``. The angle ``a`` is measured
from the reference axis ``x0`` exactly as :func:`acevis.core.grasp.rotation_from_view_angle` expects.

Implementation: features stay channels-first ``(B, D, M)`` (grid_sample's output layout) and the
MLP runs as batched matmuls ``W @ X``, so no gather/concat copies are made. The 963 inputs are
ordered ``[v (3), C_ray (plane, channel), C_geo (plane, channel, vertex)]`` - a fixed permutation of
the paper's concatenation, which a fully-connected first layer does not care about.
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from acevis.core.model.config import ModelConfig
from acevis.core.model.encoder import sample_triplane_cf


def reference_axes_torch(view: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Torch twin of :func:`acevis.core.grasp.reference_axes`: ``(x0, y0)`` ``(..., 3)`` for unit
    approach directions ``view`` ``(..., 3)``."""
    v = F.normalize(view, dim=-1)
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=v.dtype, device=v.device).expand_as(v)
    ey = torch.tensor([0.0, 1.0, 0.0], dtype=v.dtype, device=v.device).expand_as(v)
    e = torch.where(v[..., 0:1].abs() > 0.9, ey, ex)
    y0 = F.normalize(torch.linalg.cross(v, e, dim=-1), dim=-1)
    x0 = torch.linalg.cross(y0, v, dim=-1)
    return x0, y0


def ray_and_cuboid_points(centres: torch.Tensor, views: torch.Tensor, cfg: ModelConfig) -> tuple[torch.Tensor, torch.Tensor]:
    """``(ray (B, n_ray, M, 3), geo (B, 9, M, 3))``: the approach-ray samples (towards the hand first)
    and the 8 cuboid vertices (signs ``(sx, sy, sz)`` in x0, y0, v, sz fastest) followed by the centre."""
    v = F.normalize(views, dim=-1)
    t = cfg.ray_t_min + cfg.ray_step * torch.arange(cfg.n_ray, dtype=centres.dtype, device=centres.device)
    ray = centres[:, None] + t[None, :, None, None] * v[:, None]  # (B, n_ray, M, 3)
    x0, y0 = reference_axes_torch(v)
    h = 0.5 * cfg.cuboid_side
    signs = torch.tensor(
        [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)] + [[0.0, 0.0, 0.0]],
        dtype=centres.dtype, device=centres.device,
    ) * h  # (9, 3): the 8 vertices, then the centre
    geo = (centres[:, None] + signs[None, :, None, 0:1] * x0[:, None] + signs[None, :, None, 1:2] * y0[:, None]
           + signs[None, :, None, 2:3] * v[:, None])  # (B, 9, M, 3)
    return ray, geo


def grasp_query_points(centres: torch.Tensor, views: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Where the decoder reads features: ``(B, P, M, 3)`` with ``P = n_ray + 9`` (point-major).

    centres, views: ``(B, M, 3)`` (views unit, task frame). Order along P: the ray samples (towards
    the hand first), the 8 cuboid vertices, the centre.
    """
    return torch.cat(ray_and_cuboid_points(centres, views, cfg), 1)


class GraspDecoder(nn.Module):
    """``forward(planes (B, 3, C, R, R), centres (B, M, 3), views (B, M, 3)) -> dict`` with
    ``q_logit (B, M)``, ``rot (B, M, 2)`` unit ``(cos 2a, sin 2a)``, ``width (B, M)`` metres.

    Layers: ``fc_in`` (963 -> H), ``grasp_blocks`` residual blocks ``h + W1 relu(W0 relu(h))`` (the
    ONet/GIGA ResnetBlockFC, W1 initialised to zero), ``fc_out`` (H -> 4) after a ReLU.
    """

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        H = cfg.grasp_hidden
        self.fc_in = nn.Linear(cfg.grasp_in_dim, H)
        b0 = [nn.Linear(H, H) for _ in range(cfg.grasp_blocks)]
        b1 = [nn.Linear(H, H) for _ in range(cfg.grasp_blocks)]
        for lin in b1:
            nn.init.zeros_(lin.weight)
        self.blocks0 = nn.ModuleList(b0)
        self.blocks1 = nn.ModuleList(b1)
        self.fc_out = nn.Linear(H, 4)

    @staticmethod
    def _lin(lin: nn.Linear | tuple[torch.Tensor, torch.Tensor | None], x: torch.Tensor) -> torch.Tensor:
        """``W @ x + b`` for channels-first ``x (B, D, M)``."""
        W, b = (lin.weight, lin.bias) if isinstance(lin, nn.Linear) else lin
        Wb = W.expand(x.shape[0], *W.shape)
        if b is None:
            return torch.bmm(Wb, x)
        return torch.baddbmm(b[None, :, None], Wb, x)

    def features(self, planes: torch.Tensor, centres: torch.Tensor, views: torch.Tensor) -> list[torch.Tensor]:
        """The decoder inputs, channels-first: ``[v (B, 3, M), C_ray (B, 96, M), C_geo (B, 864, M)]``
        (or ``[v, C_Gp (B, 96, M)]`` without C_ray/C_geo)."""
        cfg = self.cfg
        B, M = centres.shape[:2]
        v = F.normalize(views, dim=-1)
        vt = v.transpose(1, 2)
        if not cfg.use_geo_ray:
            return [vt, sample_triplane_cf(planes, centres).reshape(B, -1, M)]
        ray, geo = ray_and_cuboid_points(centres, v, cfg)  # (B, n_ray, M, 3), (B, 9, M, 3)
        # two samplings so both outputs are contiguous (B, 3, C, P, M) blocks: no copies below
        f_ray = sample_triplane_cf(planes, ray.reshape(B, -1, 3)).reshape(B, 3, -1, cfg.n_ray, M)
        c_ray = f_ray.amax(3).reshape(B, -1, M)
        c_geo = sample_triplane_cf(planes, geo.reshape(B, -1, 3)).reshape(B, -1, M)
        return [vt, c_ray, c_geo]

    def _trunk(self, parts: list[torch.Tensor]) -> torch.Tensor:
        """The residual MLP on channels-first inputs -> raw outputs ``(B, 4, M)``. Without autograd the
        activations are updated in place (fewer passes over memory)."""
        W, b = self.fc_in.weight, self.fc_in.bias
        inplace = not torch.is_grad_enabled()
        h = None
        start = 0
        for x in parts:  # fc_in applied block-wise: no concatenated input is ever built
            d = x.shape[1]
            part = self._lin((W[:, start : start + d], b if h is None else None), x)
            h = part if h is None else h.add_(part)
            start += d
        assert h is not None and start == W.shape[1]
        for l0, l1 in zip(cast(list[nn.Linear], list(self.blocks0)), cast(list[nn.Linear], list(self.blocks1)), strict=True):
            if inplace:
                t = self._lin(l0, F.relu(h))
                h.add_(self._lin(l1, t.relu_()))
            else:
                h = h + self._lin(l1, F.relu(self._lin(l0, F.relu(h))))
        return self._lin(self.fc_out, h.relu_() if inplace else F.relu(h))

    def _outputs(self, out: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            "q_logit": out[:, 0],
            "rot": F.normalize(out[:, 1:3].transpose(1, 2), dim=-1, eps=1e-6),
            "width": torch.sigmoid(out[:, 3]) * self.cfg.w_max,
        }

    def head(self, parts: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        return self._outputs(self._trunk(parts))

    def forward(self, planes: torch.Tensor, centres: torch.Tensor, views: torch.Tensor,
                chunk: int | None = None) -> dict[str, torch.Tensor]:
        """Decode all ``M`` queries; ``chunk`` (default: 2048 without autograd, else all at once)
        processes them in slices so the activations stay in cache."""
        M = centres.shape[1]
        if chunk is None:
            chunk = M if torch.is_grad_enabled() else 2048
        if M <= chunk:
            return self._outputs(self._trunk(self.features(planes, centres, views)))
        outs = [self._trunk(self.features(planes, centres[:, i : i + chunk], views[:, i : i + chunk]))
                for i in range(0, M, chunk)]
        return self._outputs(torch.cat(outs, 2))


def angle_from_rot(rot: torch.Tensor) -> torch.Tensor:
    """In-plane angle ``a`` in (-pi/2, pi/2] from ``(cos 2a, sin 2a)`` ``(..., 2)``."""
    return 0.5 * torch.atan2(rot[..., 1], rot[..., 0])


def rot_from_angle(angle: torch.Tensor) -> torch.Tensor:
    """``(cos 2a, sin 2a)`` ``(..., 2)``: the same for ``a`` and ``a + pi``."""
    return torch.stack([torch.cos(2 * angle), torch.sin(2 * angle)], -1)
