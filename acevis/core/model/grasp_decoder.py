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

Implementation: features are channels-last ``(B, M, D)`` (:func:`sample_triplane`'s layout) and the
MLP runs as matmuls on ``(B * M, D)`` rows; ``fc_in`` is applied block-wise, so the 963-wide input is
never concatenated. ``fc_in``'s columns are stored in the order ``[v (3), C_ray (plane, channel),
C_geo (plane, channel, vertex)]`` - a fixed permutation of the paper's concatenation, which a
fully-connected first layer does not care about; the C_geo block is read as (vertex, plane,
channel) through a column permutation of the weight (:meth:`GraspDecoder.input_weights`).
"""

from __future__ import annotations

from typing import cast

import torch
import torch.nn.functional as F
from torch import nn

from acevis.core.model.config import ModelConfig
from acevis.core.model.encoder import plane_table, sample_triplane, sample_triplane_max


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
    """``(ray (B, M, n_ray, 3), geo (B, M, 9, 3))`` (query-major) for ``centres, views (B, M, 3)``:
    the approach-ray samples (towards the hand first) and the 8 cuboid vertices (signs
    ``(sx, sy, sz)`` in x0, y0, v, sz fastest) followed by the centre."""
    v = F.normalize(views, dim=-1)
    t = cfg.ray_t_min + cfg.ray_step * torch.arange(cfg.n_ray, dtype=centres.dtype, device=centres.device)
    ray = centres[:, :, None] + t[None, None, :, None] * v[:, :, None]  # (B, M, n_ray, 3)
    x0, y0 = reference_axes_torch(v)
    h = 0.5 * cfg.cuboid_side
    signs = torch.tensor(
        [[sx, sy, sz] for sx in (-1.0, 1.0) for sy in (-1.0, 1.0) for sz in (-1.0, 1.0)] + [[0.0, 0.0, 0.0]],
        dtype=centres.dtype, device=centres.device,
    ) * h  # (9, 3): the 8 vertices, then the centre
    frame = torch.stack([x0, y0, v], -2)  # (B, M, 3 axes, 3)
    geo = centres[:, :, None] + signs @ frame  # (B, M, 9, 3)
    return ray, geo


def grasp_query_points(centres: torch.Tensor, views: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Where the decoder reads features: ``(B, M, P, 3)`` with ``P = n_ray + 9``.

    centres, views: ``(B, M, 3)`` (views unit, task frame). Order along P: the ray samples (towards
    the hand first), the 8 cuboid vertices, the centre.
    """
    return torch.cat(ray_and_cuboid_points(centres, views, cfg), 2)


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
        self.inference_dtype: torch.dtype = torch.float32
        """dtype of the MLP's matmuls without autograd (training always runs fp32):
        :func:`acevis.core.model.precision.set_inference_precision` sets it."""

    def input_weights(self) -> list[torch.Tensor]:
        """``fc_in``'s weight split into the blocks that multiply :meth:`features`' parts: ``[W_v (H, 3),
        W_ray (H, 96), W_geo (H, 864)]`` with W_geo's columns reordered from the stored (plane,
        channel, vertex) to the features' (vertex, plane, channel)."""
        cfg = self.cfg
        W = self.fc_in.weight
        D = cfg.point_dim
        if not cfg.use_geo_ray:
            return [W[:, :3], W[:, 3:]]
        H = W.shape[0]
        w_geo = W[:, 3 + D :].reshape(H, 3, cfg.feat_dim, 9).permute(0, 3, 1, 2).reshape(H, 9 * D)
        return [W[:, :3], W[:, 3 : 3 + D], w_geo]

    def features(self, planes: torch.Tensor, centres: torch.Tensor, views: torch.Tensor,
                 table: torch.Tensor | None = None) -> list[torch.Tensor]:
        """The decoder inputs, channels-last: ``[v (B, M, 3), C_ray (B, M, 96), C_geo (B, M, 864)]``
        (or ``[v, C_Gp (B, M, 96)]`` without C_ray/C_geo); C_geo ordered (vertex, plane, channel).
        ``table``: :func:`plane_table` of ``planes`` (made here when not given)."""
        cfg = self.cfg
        table = plane_table(planes) if table is None else table
        B, M = centres.shape[:2]
        v = F.normalize(views, dim=-1)
        if not cfg.use_geo_ray:
            return [v, sample_triplane(planes, centres, table).reshape(B, M, -1)]
        ray, geo = ray_and_cuboid_points(centres, v, cfg)  # (B, M, n_ray, 3), (B, M, 9, 3)
        c_ray = sample_triplane_max(planes, ray.reshape(B, -1, 3), cfg.n_ray, table)  # (B, M, 96)
        c_geo = sample_triplane(planes, geo.reshape(B, -1, 3), table).reshape(B, M, -1)
        return [v, c_ray, c_geo]

    def _trunk(self, parts: list[torch.Tensor], weights: list[torch.Tensor] | None = None) -> torch.Tensor:
        """The residual MLP on channels-last inputs -> raw outputs ``(B, M, 4)``. Without autograd the
        activations are updated in place (fewer passes over memory), in :attr:`inference_dtype`.
        ``weights``: ``fc_in``'s blocks for ``parts`` (default :meth:`input_weights`)."""
        B, M = parts[0].shape[:2]
        inplace = not torch.is_grad_enabled()
        weights = self.input_weights() if weights is None else weights
        if inplace and self.inference_dtype != parts[0].dtype:
            return self._trunk_lowp(parts, self.inference_dtype, weights)
        h: torch.Tensor | None = None
        for x, W in zip(parts, weights, strict=True):  # fc_in block by block: no concatenation
            x2 = x.reshape(B * M, -1)
            if h is None:  # a new tensor (in place on the bias expanded to one row would write fc_in.bias)
                h = torch.addmm(self.fc_in.bias, x2, W.t())
            else:
                h = h.addmm_(x2, W.t()) if inplace else torch.addmm(h, x2, W.t())
        assert h is not None
        for l0, l1 in zip(cast(list[nn.Linear], list(self.blocks0)), cast(list[nn.Linear], list(self.blocks1)), strict=True):
            if inplace:
                t = F.linear(F.relu(h), l0.weight, l0.bias)
                h.add_(F.linear(t.relu_(), l1.weight, l1.bias))
            else:
                h = h + l1(F.relu(l0(F.relu(h))))
        out = self.fc_out(h.relu_() if inplace else F.relu(h))
        return out.reshape(B, M, 4)

    def _trunk_lowp(self, parts: list[torch.Tensor], dtype: torch.dtype,
                    weights: list[torch.Tensor] | None = None) -> torch.Tensor:
        """:meth:`_trunk` without autograd with the matmuls in ``dtype`` (bfloat16: oneDNN accumulates
        in fp32; on CPUs with native bf16 dot products, AVX512_BF16 / AMX, about 3x faster than
        fp32). The residual stream stays fp32; the output ``(B, M, 4)`` is fp32."""
        B, M = parts[0].shape[:2]
        h = self.fc_in.bias.expand(B * M, -1).clone()
        for x, W in zip(parts, self.input_weights() if weights is None else weights, strict=True):
            h.add_(torch.mm(x.reshape(B * M, -1).to(dtype), W.t().to(dtype)))
        for l0, l1 in zip(cast(list[nn.Linear], list(self.blocks0)), cast(list[nn.Linear], list(self.blocks1)), strict=True):
            t = F.linear(F.relu(h).to(dtype), l0.weight.to(dtype), l0.bias.to(dtype))
            h.add_(F.linear(t.relu_(), l1.weight.to(dtype), l1.bias.to(dtype)))
        return self.fc_out(h.relu_()).reshape(B, M, 4)

    def fused_weights(self) -> tuple[torch.Tensor, list[torch.Tensor], list[torch.Tensor], torch.Tensor]:
        """The MLP's layers as ``(out, in + 1)`` matrices ``[W | b]``, for inputs with a trailing row
        (or column) of ones (:meth:`_forward_kernel`: no bias copy before each matmul, the residual
        add inside the second matmul of a block): ``fc_in`` for the rows ``[v, C_ray, C_geo (vertex,
        plane, channel), 1]`` (:meth:`input_weights`), ``blocks0``, ``blocks1``, ``fc_out``. Kept
        between calls while no parameter changed (same storage and version)."""
        params = list(self.parameters())
        key = tuple((q.data_ptr(), q._version, q.dtype, q.device) for q in params)
        cached = self.__dict__.get("_fused_weights_cache")
        if cached is None or cached[0] != key:
            def aug(W: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
                return torch.cat([W, bias[:, None]], 1).detach().contiguous()

            l0s = cast(list[nn.Linear], list(self.blocks0))
            l1s = cast(list[nn.Linear], list(self.blocks1))
            cached = (key, (aug(torch.cat(self.input_weights(), 1), self.fc_in.bias),
                            [aug(lin.weight, lin.bias) for lin in l0s], [aug(lin.weight, lin.bias) for lin in l1s],
                            aug(self.fc_out.weight, self.fc_out.bias)))
            self.__dict__["_fused_weights_cache"] = cached
        return cached[1]

    def _forward_kernel(self, planes: torch.Tensor, table: torch.Tensor, centres: torch.Tensor,
                        views: torch.Tensor, chunk: int | None) -> dict[str, torch.Tensor] | None:
        """:meth:`forward` without autograd with :meth:`features` in one C kernel pass per slice of
        ``chunk`` queries (default 512: the slice's input rows, ``chunk x 964`` floats, and its
        activations stay in cache), written straight into the rows ``fc_in`` multiplies as one
        matmul. In fp32 the activations are kept transposed, ``(H + 1, chunk)`` with a last row of
        ones, so that each layer is one matmul ``[W | b] @ [a; 1]`` into contiguous preallocated
        rows (:meth:`fused_weights`; no bias copies, no strided outputs), the ReLUs in place: the
        torch code's outputs within float rounding (tested). None where it does not apply (no
        C_ray/C_geo, not float32 on the CPU, no compiler): :meth:`forward` then runs the torch code."""
        cfg = self.cfg
        if not cfg.use_geo_ray or table.dtype != torch.float32 or table.device.type != "cpu" \
                or centres.dtype != torch.float32 or views.dtype != torch.float32 or table.shape[1] > 256 \
                or centres.shape[1] == 0:
            return None
        from acevis.core.ckernel import kernels

        lib = kernels()
        if lib is None:
            return None
        B, M = centres.shape[:2]
        C, R = planes.shape[2], planes.shape[-1]
        D, H = cfg.grasp_in_dim, cfg.grasp_hidden
        step = min(int(chunk or 512), M)
        tab = table.detach().contiguous()
        cen = centres.detach().contiguous()
        vie = views.detach().expand_as(cen).contiguous()
        lowp = self.inference_dtype != torch.float32
        parts_w = self.input_weights() if lowp else []
        cuts = [0, 3, 3 + cfg.point_dim, D]
        w_in, w0, w1, w_out = self.fused_weights() if not lowp else (None, [], [], None)
        blocks = list(zip(w0, w1, strict=True))
        rows = torch.empty(step, D + 1, dtype=torch.float32)
        rows[:, D] = 1.0  # the kernel writes columns 0 .. D-1

        def activations(n: int) -> tuple[torch.Tensor, ...]:
            """h, [relu(h); 1], [relu(block0); 1] (transposed, n columns), their first H rows, the output."""
            h = torch.empty(H, n, dtype=torch.float32)
            r = torch.empty(H + 1, n, dtype=torch.float32)
            t = torch.empty(H + 1, n, dtype=torch.float32)
            r[H] = 1.0
            t[H] = 1.0
            return h, r, t, r[:H], t[:H], torch.empty(4, n, dtype=torch.float32)

        full = activations(step) if not lowp else ()
        tail: tuple[torch.Tensor, ...] = ()
        out = torch.empty(B, M, 4, dtype=torch.float32)
        per_volume = 3 * (R + 1) ** 2 * C * tab.element_size()
        tab_p, cen_p, vie_p, rows_p = tab.data_ptr(), cen.data_ptr(), vie.data_ptr(), rows.data_ptr()
        geo = (cfg.n_ray, cfg.ray_t_min, cfg.ray_step, 0.5 * cfg.cuboid_side)
        for b in range(B):
            for i in range(0, M, step):
                n = min(step, M - i)
                off = (b * M + i) * 3 * cen.element_size()
                lib.grasp_features(tab_p + b * per_volume, R, C, cen_p + off, vie_p + off, n, *geo, rows_p, D + 1)
                if lowp:  # the low-precision matmuls block by block, as on the torch code's parts
                    x = rows[:n, :D].reshape(1, n, D)
                    out[b, i : i + n] = self._trunk([x[..., a:c] for a, c in zip(cuts[:-1], cuts[1:], strict=True)],
                                                    parts_w)[0]
                    continue
                assert w_in is not None and w_out is not None
                if n != step and (not tail or tail[0].shape[1] != n):
                    tail = activations(n)
                h, r, t, rh, th, o = full if n == step else tail
                torch.mm(w_in, rows[:n].t(), out=h)
                for a0, a1 in blocks:  # h + W1 relu(W0 relu(h) + b0) + b1
                    torch.clamp_min(h, 0.0, out=rh)
                    torch.mm(a0, r, out=th).relu_()
                    h.addmm_(a1, t)
                torch.clamp_min(h, 0.0, out=rh)
                torch.mm(w_out, r, out=o)
                out[b, i : i + n] = o.t()
        return self._outputs(out)

    def _outputs(self, out: torch.Tensor) -> dict[str, torch.Tensor]:
        return {
            "q_logit": out[..., 0],
            "rot": F.normalize(out[..., 1:3], dim=-1, eps=1e-6),
            "width": torch.sigmoid(out[..., 3]) * self.cfg.w_max,
        }

    def head(self, parts: list[torch.Tensor]) -> dict[str, torch.Tensor]:
        return self._outputs(self._trunk(parts))

    def forward(self, planes: torch.Tensor, centres: torch.Tensor, views: torch.Tensor,
                chunk: int | None = None) -> dict[str, torch.Tensor]:
        """Decode all ``M`` queries; ``chunk`` (default: 2048 without autograd, else all at once)
        processes them in slices so the activations stay in cache."""
        M = centres.shape[1]
        table = plane_table(planes)
        if not torch.is_grad_enabled():
            fused = self._forward_kernel(planes, table, centres, views, chunk)
            if fused is not None:
                return fused
        if chunk is None:
            chunk = M if torch.is_grad_enabled() else 2048
        if M <= chunk:
            return self._outputs(self._trunk(self.features(planes, centres, views, table)))
        outs = [self._trunk(self.features(planes, centres[:, i : i + chunk], views[:, i : i + chunk], table))
                for i in range(0, M, chunk)]
        return self._outputs(torch.cat(outs, 1))


def rot_from_angle(angle: torch.Tensor) -> torch.Tensor:
    """``(cos 2a, sin 2a)`` ``(..., 2)``: the same for ``a`` and ``a + pi``."""
    return torch.stack([torch.cos(2 * angle), torch.sin(2 * angle)], -1)
