"""Stages 2-5 of the detector, one function each, over :class:`Candidates` (see
:mod:`acevis.core.antipodal` for the method): the closing line, the collision test, the closing
sweep and the score. Every stage is a few batched ``grid_sample`` passes over all candidates."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from acevis.core.antipodal.candidates import Candidates, Scores, Sweep
from acevis.core.antipodal.config import GeometricDetectorConfig
from acevis.core.antipodal.fields import Fields
from acevis.core.geometry import Bbox
from acevis.core.grasp import W_MAX


def closing_line(fields: Fields, cand: Candidates, c: GeometricDetectorConfig, max_width: float,
                 bbox: Bbox | None) -> tuple[Candidates, int]:
    """Stage 2: the central closing line through each centre (grasp y). The centre must be inside
    the object, the contacts (zero crossings) the nearest free samples on both sides, their
    distance in [min_width, max_width - 2 min_clearance], both in ``bbox`` grown by
    ``bbox_margin`` (when given) and on observed surface (share >= ``min_observed``).

    Returns the survivors re-centred midway between their contacts (``half_w``, ``shift``,
    ``observed`` set) and how many passed the geometric tests before the observed-ness check."""
    centres, rot = cand.centres, cand.rot
    dev = centres.device
    W = max_width
    f32: dict[str, Any] = dict(dtype=torch.float32, device=dev)
    n_half = int(math.ceil(W / c.line_step))
    ys = torch.arange(-n_half, n_half + 1, **f32) * c.line_step  # (M,) line offsets along y
    m0, M = n_half, len(ys)
    cg = fields.to_grid(centres)  # (N, 3) grid coordinates
    yg = fields.dir_to_grid(rot[:, :, 1])  # grid displacement per metre along y
    S = fields.s_at(cg[:, None] + ys[None, :, None] * yg[:, None])  # (N, M)
    free = S >= 0
    mi = torch.arange(M, device=dev)
    left_free, right_free = free & (mi < m0), free & (mi > m0)
    il = torch.where(left_free, mi, torch.full_like(mi, -1)).amax(1)
    ir = torch.where(right_free, mi, torch.full_like(mi, M)).amin(1)
    keep = ~free[:, m0] & left_free.any(1) & right_free.any(1)
    il, ir = il.clamp(0, M - 2), ir.clamp(1, M - 1)
    yl = _crossing(S, ys, il, il + 1)
    yr = _crossing(S, ys, ir, ir - 1)
    width_c = yr - yl
    keep &= (width_c >= c.min_width) & (width_c <= W - 2 * c.min_clearance)
    if bbox is not None:  # both contacts on the target, not one on a neighbour
        lo = torch.as_tensor(np.asarray(bbox.lo) - c.bbox_margin, **f32)
        hi = torch.as_tensor(np.asarray(bbox.hi) + c.bbox_margin, **f32)
        for y_c in (yl, yr):
            p_c = centres + y_c[:, None] * rot[:, :, 1]
            keep &= ((p_c >= lo) & (p_c <= hi)).all(1)
    # observed-ness at the contacts (only for the survivors)
    k1 = torch.nonzero(keep).squeeze(1)
    o = fields.o_at(torch.stack([cg[k1] + yl[k1, None] * yg[k1], cg[k1] + yr[k1, None] * yg[k1]], 1))
    obs_c = o.amin(1) if len(k1) else o.new_zeros(0)
    n_line = len(k1)
    k1 = k1[obs_c >= c.min_observed]
    obs_c = obs_c[obs_c >= c.min_observed]
    out = cand.select(k1)
    shift = 0.5 * (yl + yr)[k1]
    out.centres = centres[k1] + shift[:, None] * rot[k1, :, 1]
    out.half_w, out.shift, out.observed = 0.5 * width_c[k1], shift, obs_c
    return out, n_line


def collision(fields: Fields, cand: Candidates, c: GeometricDetectorConfig, finger_points: np.ndarray,
              palm_points: np.ndarray) -> Candidates:
    """Stage 3: the opened gripper at each (re-centred) pose, fingers (``finger_points`` (P1, 3),
    grasp frame) then the palm (``palm_points`` (P2, 3)), must keep ``min_clearance`` from every
    obstacle (S < 0). Returns the survivors with ``cg``, ``axes_g``, ``clearance`` and the
    unobserved shares of their finger and palm points set."""
    dev = cand.centres.device
    f32: dict[str, Any] = dict(dtype=torch.float32, device=dev)
    n = len(cand)
    cg = fields.to_grid(cand.centres)
    axes_g = fields.dir_to_grid(cand.rot.transpose(1, 2))  # (N, 3 axes, 3) grid displacement per metre
    clearance = torch.full((n,), float("inf"), **f32)
    unobs = torch.zeros((2, n), **f32)  # unobserved share of the finger / palm points
    alive = torch.arange(n, device=dev)
    for part, P in enumerate((finger_points, palm_points)):
        Pt = torch.as_tensor(P, **f32)
        pts = cg[alive, None] + torch.einsum("pa,nag->npg", Pt, axes_g[alive])
        s_p, o_p = fields.so_at(pts)
        smin = s_p.amin(1) * fields.trunc if len(alive) else clearance[:0]
        clearance[alive] = torch.minimum(clearance[alive], smin)
        unobs[part, alive] = 1.0 - o_p.mean(1) if len(alive) else clearance[:0]
        alive = alive[smin >= c.min_clearance]
    out = cand.select(alive)
    out.cg, out.axes_g, out.clearance = cg[alive], axes_g[alive], clearance[alive]
    out.unobserved_fingers, out.unobserved_palm = unobs[0, alive], unobs[1, alive]
    return out


def closing_sweep(fields: Fields, cand: Candidates, c: GeometricDetectorConfig, max_width: float) -> Sweep:
    """Stage 4: lines across the finger pads (``pad_x`` x ``pad_z``) swept from just inside the
    central contacts out to the open fingers must meet no obstacle beyond the contacts; the pad
    lines near the centre that touch the object there form the contact patch, whose normals are
    averaged, and the faces' tilt across the pad is read from where the lines meet them."""
    half_w, cg, axes_g = cand.need("half_w"), cand.need("cg"), cand.need("axes_g")
    dev = cg.device
    W = max_width
    tol = c.contact_tolerance
    f32: dict[str, Any] = dict(dtype=torch.float32, device=dev)
    px, pz = torch.as_tensor(c.pad_x, **f32), torch.as_tensor(c.pad_z, **f32)
    lx, lz = (t.reshape(-1) for t in torch.meshgrid(px, pz, indexing="ij"))  # (L,)
    base = cg[:, None] + lx[None, :, None] * axes_g[:, None, 0] + lz[None, :, None] * axes_g[:, None, 2]  # (N, L, 3)
    # only the outer windows matter, from just inside the central contacts out to the open
    # fingers: there each line either touches the object at the contact, meets something
    # further out (the finger would hit it first), or nothing (no support there)
    M_w = max(4, int(math.ceil((0.5 * W - 0.5 * c.min_width + tol + c.line_step) / c.line_step / 2)) + 1)
    w0 = (half_w - tol - c.line_step).clamp(min=0.0)  # (N,)
    u = torch.linspace(0.0, 1.0, M_w, **f32)
    yw = w0[:, None] + u[None] * (0.5 * W - w0)[:, None]  # (N, M_w) outward distances
    sides = torch.tensor([1.0, -1.0], **f32)
    yw_s = sides[None, :, None] * yw[:, None]  # (N, 2, M_w) signed offsets along y
    # (N, L, 2, M_w) samples; O2: the unobserved share of the closing path (each line from
    # just inside its contact out to the open finger)
    S2, O2 = fields.so_at(base[:, :, None, None] + yw_s[:, None, :, :, None] * axes_g[:, None, None, None, 1])
    occ2 = S2 < 0
    u_sweep = 1.0 - O2.mean((1, 2, 3))
    mi2 = torch.arange(M_w, device=dev)
    hit_side = occ2.any(3)  # (N, L, 2)
    i_o = torch.where(occ2, mi2, torch.full_like(mi2, -1)).amax(3).clamp(min=0)  # outermost occupied
    i_f = (i_o + 1).clamp(max=M_w - 1)
    so_ = S2.gather(3, i_o[..., None])[..., 0]
    sf = S2.gather(3, i_f[..., None])[..., 0]
    wgt = torch.where(i_f == i_o, torch.ones_like(sf), (sf / (sf - so_).clamp(min=1e-6)).clamp(0.0, 1.0))
    y_f = yw.gather(1, i_f.flatten(1)).reshape(i_f.shape)
    y_o = yw.gather(1, i_o.flatten(1)).reshape(i_o.shape)
    y_out = torch.where(hit_side, y_f + wgt * (y_o - y_f), torch.zeros_like(sf))  # (N, L, 2) outward distance
    hit_r, hit_l = hit_side[..., 0], hit_side[..., 1]
    y_r, y_l = y_out[..., 0], -y_out[..., 1]
    ok = (y_out.amax((1, 2)) <= half_w + tol)  # nothing in the sweep beyond the contacts
    patch_line = (lz >= -c.patch_depth - 1e-9)[None]
    in_r = hit_r & patch_line & ((y_r - half_w[:, None]).abs() <= tol)
    in_l = hit_l & patch_line & ((y_l + half_w[:, None]).abs() <= tol)
    patch = 0.5 * (in_r.sum(1) + in_l.sum(1)).to(torch.float32) / max(int(patch_line.sum()), 1)
    nrm = fields.normal_at(torch.stack([base + y_r[..., None] * axes_g[:, None, 1],
                                        base + y_l[..., None] * axes_g[:, None, 1]], 2))  # (N, L, 2, 3)
    n_r = torch.nn.functional.normalize((nrm[:, :, 0] * in_r[..., None]).sum(1), dim=1, eps=1e-9)
    n_l = torch.nn.functional.normalize((nrm[:, :, 1] * in_l[..., None]).sum(1), dim=1, eps=1e-9)
    # the +y finger pushes along -y onto a surface whose outward normal should be +y (and v.v.)
    yax = cand.rot[:, :, 1]
    cos_min = torch.minimum((n_r * yax).sum(1), -(n_l * yax).sum(1))
    theta = torch.arccos(cos_min.clamp(-1.0, 1.0))
    # the faces' tilt across the pad from where the pad lines meet them (robust where the
    # TSDF's gradient rounds a box's corner: a closing axis 30 deg off a face can show
    # averaged normals within the cone there, but not contact offsets that are level)
    theta = torch.maximum(theta, torch.maximum(_tilt(lx, y_r, in_r), _tilt(lx, -y_l, in_l)))
    ok &= (theta <= math.radians(c.friction_cone_deg)) & in_r.any(1) & in_l.any(1)
    return Sweep(ok, patch, theta, u_sweep)


def score(cand: Candidates, sweep: Sweep, c: GeometricDetectorConfig, max_width: float) -> Scores:
    """Stage 5: the measures, each in [0, 1] (1 = best), and the score, a product of factors
    ``1 - weight * (1 - measure)`` (weights calibrated on SAPIEN, see the config), times
    ``(1 - u) ** unobserved_penalty`` in 'penalize' mode; candidates whose antipodality, patch or
    observed-ness is 0 fail. Width = central contact distance + ``width_margin``."""
    half_w, obs_c, clearance = cand.need("half_w"), cand.need("observed"), cand.need("clearance")
    fc = math.radians(c.friction_cone_deg)
    antipodality = (1.0 - (sweep.theta / fc) ** 4).clamp(0.0, 1.0)
    m_clear = (clearance / c.clearance_scale).clamp(0.0, 1.0)
    f_obs = ((obs_c - c.min_observed) / max(1.0 - c.min_observed, 1e-6)).clamp(0.0, 1.0)
    u_finger = 0.5 * (cand.need("unobserved_fingers") + sweep.unobserved_sweep)
    tilt = torch.rad2deg(torch.arccos((-cand.rot[:, 2, 2]).clamp(-1.0, 1.0)))
    side = ((tilt - c.side_approach_from_deg) / max(90.0 - c.side_approach_from_deg, 1e-6)).clamp(0.0, 1.0)
    ok = sweep.ok & ((antipodality * sweep.patch * f_obs) > 0)
    quality = ((1.0 - c.antipodality_weight * (1.0 - antipodality))
               * (1.0 - c.patch_weight * (1.0 - sweep.patch))
               * (1.0 - c.clearance_weight * (1.0 - m_clear))
               * (1.0 - c.observed_weight * (1.0 - f_obs))
               * (1.0 - c.side_approach_weight * side))
    if c.unobserved == "penalize":
        quality = quality * (1.0 - u_finger).clamp(0.0, 1.0) ** c.unobserved_penalty
    quality = quality.clamp(0.0, 1.0)
    width = (2.0 * half_w + c.width_margin).clamp(0.0, min(max_width, W_MAX))
    return Scores(ok, quality, antipodality, f_obs, u_finger, width)


def _tilt(x: torch.Tensor, y: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """Angle (N,) radians of the least-squares line through the points ``(x (L,), y (N, L))`` weighted by
    ``w`` (N, L) bool: the slope of the contact offsets across the pad (0 where the weighted
    points do not span two x positions)."""
    wf = w.to(y.dtype)
    n = wf.sum(1).clamp(min=1.0)
    xm = (wf * x[None]).sum(1) / n
    ym = (wf * y).sum(1) / n
    dx = x[None] - xm[:, None]
    sxx = (wf * dx * dx).sum(1)
    sxy = (wf * dx * (y - ym[:, None])).sum(1)
    slope = torch.where(sxx > 1e-12, sxy / sxx.clamp(min=1e-12), torch.zeros_like(sxx))
    return torch.atan(slope.abs())


def _crossing(S: torch.Tensor, ys: torch.Tensor, i_free: torch.Tensor, i_occ: torch.Tensor) -> torch.Tensor:
    """Offset along a line where ``S`` (..., M) crosses zero between samples ``i_free`` (S >= 0) and
    ``i_occ`` (S < 0) (index tensors (...)); the occupied sample's offset where they coincide."""
    sf = S.gather(-1, i_free[..., None])[..., 0]
    so = S.gather(-1, i_occ[..., None])[..., 0]
    w = (sf / (sf - so).clamp(min=1e-6)).clamp(0.0, 1.0)
    w = torch.where(i_free == i_occ, torch.ones_like(w), w)
    return ys[i_free] + w * (ys[i_occ] - ys[i_free])
