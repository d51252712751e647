"""Model-free antipodal grasp detection on the TSDF (batched torch).

The detector samples thousands of parallel-jaw grasp candidates around the target, rejects those
whose gripper would hit an obstacle (observed occupied space, and unobserved space that is likely
solid, see below), and scores the rest by how antipodal, well supported, clear and observed their
contacts are and how much of the fingers' volume was never seen. Everything runs as a few batched
tensor passes (trilinear ``grid_sample`` over all candidate points at once), each pass only over
the candidates the previous one kept.

Frames: the grasp frame of :mod:`acevis.core.grasp` (+z approach, +y closing axis, origin
between the finger pads, fingertips at ``+tip_offset``); results are in the world frame.

Unobserved space (``unobserved = "penalize"``, the default; :func:`unobserved_classes`). From a
single view the thin wedges beside an object, exactly where a finger of a top-down grasp goes,
are never seen; counting them as occupied (``unobserved = "occupied"``, the old rule) rejects
nearly every single-view grasp. Unobserved voxels are split by what the observations around them
say:

* *shadow*: an observed free voxel within ``deep_unobserved`` (1.5 cm): free for the tests;
* *hidden*: farther from observed free space, and within ``hidden_distance`` (3 cm) of an
  observed occupied voxel or under one in its column (world z): inside an object or right behind
  a seen surface, an obstacle like observed occupied space;
* *remote*: the rest, far from anything seen (outside the views, e.g. above the scene at the edge
  of a close-up top view, where the 20 cm palm often reaches): free for the tests.

The unobserved share ``u`` of the fingers and their closing path lowers the score instead.

Fields sampled from the TSDF (task frame, trilinear):

* ``S`` = tsdf where observed, -1 at obstacles among the unobserved voxels, +0.25 at the others
  ('penalize'; -1 at every unobserved voxel with 'occupied'): ``S < 0`` is "an obstacle".
  ``S * trunc`` approximates the distance to the nearest surface (along the camera rays).
* ``O`` = share of observed voxels around a point, in [0, 1].
* ``grad S`` (central differences): the outward surface normal at contacts.

Pipeline per call (:meth:`AntipodalDetector.detect`; :meth:`AntipodalDetector.score` runs steps
2-5 on given poses):

1. Candidates: centres near the observed target surface (voxels with tsdf <= 0 in the bbox,
   moved a random distance inward along the normal) plus uniform ones in the bbox; approach
   directions top-down, tilted on the upper hemisphere, and along the latest view; in-plane
   angles in [0, pi) (half-turn symmetry), half of them aligned with the local surface normal.
2. Closing line through the centre: the centre must be inside the object; the two contacts are
   where the line leaves it on either side; both must lie on *observed* surface (share of
   observed voxels >= ``min_observed``) and inside the target bbox grown by ``bbox_margin``. The
   grasp is re-centred midway between the contacts (the Panda's fingers close symmetrically).
3. Collision: fingers opened to ``max_width`` and the palm, sampled on a grid of points, must
   keep ``min_clearance`` from every obstacle.
4. Closing sweep: lines across the finger pads (``pad_x`` x ``pad_z``) must meet no obstacle
   before the object's contacts on the central line; the pad lines near the centre that touch the
   object there form the contact patch; contact normals are averaged over the patch, and the
   faces' tilt across the pad is read from where the lines meet them (theta is the worse of the
   two: the TSDF rounds a box's corners, so averaged normals alone can look antipodal there).
5. Score: a product of factors ``1 - w (1 - m)`` over the measures m in [0, 1] (antipodality
   ``1 - (theta / cone)^4``; patch = share of the pad lines near the centre touching the object;
   clearance = min distance of the opened gripper to an obstacle over ``clearance_scale``;
   observed-ness of the contacts), a side-approach factor for near-horizontal approaches, and
   ``(1 - u) ** unobserved_penalty``. The weights are calibrated on SAPIEN packed scenes (arm
   execution): over 120 evaluation episodes, executed grasps with q >= 0.9 succeeded 98-100 %
   (docs/results/detector_calibration.md). Width = central contact distance + ``width_margin``,
   clipped to [0, ``max_width``].

Known bias: a projective TSDF fused from views all around bleeds thin objects' faces outward by
a few millimetres (voxels just outside a face are also seen *through* the object within the
truncation band, and those negative observations pull the average down), so widths come out
~2-5 mm per side wider than the object on a 7.5 mm grid. The same band marks a few millimetres
of a single view's shadow behind an object's top edge as occupied.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.geometry import Bbox
from acevis.core.grasp import W_MAX, GraspSet, rotation_from_view_angle
from acevis.core.gripper import PANDA_GRIPPER, GripperGeometry
from acevis.core.raycast import GridTensors
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume


@dataclass
class GeometricDetectorConfig:
    """Model-free antipodal grasp detector on the TSDF."""

    num_candidates: int = 4096
    """Grasp candidates sampled per call."""
    surface_fraction: float = 0.75
    """Share of candidate centres drawn near the observed target surface (the rest uniform in the bbox)."""
    max_inward_offset: float = 0.025
    """Surface centres move inward along the surface normal by a uniform distance up to this (metres)."""
    top_down_fraction: float = 0.3
    """Share of candidates approaching straight down."""
    view_fraction: float = 0.2
    """Share of candidates approaching along the latest view direction (when one is given and not pointing up)."""
    tilt_deg: tuple[float, ...] = (30.0, 60.0, 90.0)
    """Tilts of the other approach directions from straight down (degrees; 90 = horizontal)."""
    n_azimuth: int = 8
    """Azimuths per tilt (every 360 / n degrees)."""
    normal_aligned_fraction: float = 0.5
    """Share of surface candidates whose closing axis follows the surface normal (the rest: uniform angle)."""
    friction_cone_deg: float = 20.0
    """Half-angle of the friction cone: both contact normals must lie within it around the closing axis (degrees)."""
    line_step: float = 0.002
    """Spacing of the samples along closing lines (metres)."""
    unobserved: Literal["penalize", "occupied"] = "penalize"
    """How unobserved (weight-0) voxels count. 'occupied': every one is an obstacle (the old
    conservative rule: from one view the thin shadows beside an object, where a finger goes, reject
    nearly every grasp; measured on SAPIEN, 0 % success from the initial or the top view, all
    aborts). 'penalize': only *hidden* unobserved space (far from observed free space and inside or
    behind a seen surface, see :func:`unobserved_classes`) is an obstacle; the rest is free for the
    collision and closing tests and its share of the fingers' volume lowers the score
    (``unobserved_penalty``)."""
    deep_unobserved: float = 0.015
    """'penalize': unobserved voxels with an observed free voxel within this (metres) are shadows
    (never obstacles); the others are deep."""
    hidden_distance: float = 0.03
    """'penalize': deep unobserved voxels within this (metres) of an observed occupied voxel, or
    under one in their column, are obstacles (inside an object or right behind a seen surface);
    deep ones with no seen surface near or above them (outside the views) are not."""
    unobserved_penalty: float = 0.5
    """'penalize': score factor ``(1 - u) ** unobserved_penalty``, u = unobserved share of the opened
    fingers' volume and of their closing path (from the contacts out to the fingers), averaged
    (0: no penalty). On SAPIEN grasps with u in 0.03-0.14 still succeeded ~95 %."""
    min_clearance: float = 0.001
    """Fingers (opened to max width) and palm must stay this far from any obstacle: observed
    occupied space and unobserved space as ``unobserved`` says (metres)."""
    clearance_scale: float = 0.005
    """Clearance at which the clearance factor of the score reaches 1 (metres)."""
    contact_tolerance: float = 0.004
    """A pad line is in contact when it meets the object within this of the finger's stop (metres); a line
    that meets anything further out than the contact by more than this rejects the grasp (closing sweep)."""
    pad_x: tuple[float, ...] = (-0.007, 0.0, 0.007)
    """Offsets across the finger width of the closing-sweep lines (metres, grasp x)."""
    pad_z: tuple[float, ...] = (-0.03, -0.015, 0.0, 0.008)
    """Offsets along the approach of the closing-sweep lines (metres, grasp z; fingertips at +tip_offset)."""
    patch_depth: float = 0.015
    """Sweep lines at z >= -patch_depth form the contact patch (the score's patch factor is the share in contact)."""
    min_observed: float = 0.5
    """Share of observed voxels a contact needs (below: rejected); the observed-ness factor rises from here to 1."""
    bbox_margin: float = 0.015
    """Both contacts must lie in the target bbox grown by this (metres): a grasp that closes across the
    target and a neighbour is not a grasp on the target."""
    min_width: float = 0.004
    """Thinnest object part to grasp (contact distance, metres)."""
    width_margin: float = 0.01
    """Added to the contact distance for the reported opening width (metres)."""
    antipodality_weight: float = 0.2
    """Score factor ``1 - w (1 - antipodality)``, antipodality = ``1 - (theta / cone)^4`` (theta: the
    worse angle between a contact normal, or the face's tilt across the pad, and the closing axis;
    theta beyond the cone is rejected). w = 1: the factor falls to 0 at the cone's edge; on SAPIEN
    (friction 0.8, a 39 deg cone) grasps with antipodality < 0.4 still succeeded ~98 %.
    Calibrated values of all score weights: docs/results/detector_calibration.md."""
    patch_weight: float = 0.05
    """Score factor ``1 - w (1 - patch)``, patch = share of the pad lines near the centre touching
    observed surface at the contact (single views: typically 0.5-0.7; on SAPIEN it hardly changed
    the outcome)."""
    clearance_weight: float = 0.1
    """Score factor ``1 - w (1 - min(1, clearance / clearance_scale))``."""
    observed_weight: float = 0.25
    """Score factor ``1 - w (1 - observed)``, observed = how far the contacts' share of observed voxels
    is above ``min_observed`` (0 there, 1 fully observed); weakly observed contacts are where the
    fingers closed on nothing on SAPIEN."""
    side_approach_from_deg: float = 60.0
    """Approaches tilted more than this from straight down (degrees) ramp the side-approach factor down."""
    side_approach_weight: float = 0.5
    """Score factor ``1 - w * clip((tilt - from) / (90 - from), 0, 1)``: horizontal approaches failed
    ~half the time on SAPIEN before the gripper arrived (the arm behind the hand meets the table or
    a neighbour at the pre-grasp pose, which this gripper-only model does not see)."""
    max_grasps: int = 0
    """Return at most this many grasps, best first (0: all that pass)."""


@dataclass
class _Fields:
    """Sampling fields over the task cube, read with ``grid_sample`` at *grid coordinates*
    (``g = M p_world + m`` in [-1, 1]^3, axis order (k, j, i); see :meth:`to_grid`).

    SO (1, 2, R, R, R): S and O (one ``grid_sample`` reads both), grad (1, 3, R, R, R) of S in task
    axes per metre.
    """

    SO: torch.Tensor
    grad: torch.Tensor
    M: torch.Tensor  # (3, 3) world -> grid coordinates (linear part)
    m: torch.Tensor  # (3,)
    R_tw: torch.Tensor  # (3, 3) task <- world rotation
    trunc: float

    def to_grid(self, p_world: torch.Tensor) -> torch.Tensor:
        return p_world @ self.M.T + self.m

    def dir_to_grid(self, d_world: torch.Tensor) -> torch.Tensor:
        return d_world @ self.M.T

    @staticmethod
    def _sample(field: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        shape = g.shape[:-1]
        n = int(np.prod(shape)) if len(shape) else 1
        if n == 0:
            return field.new_zeros(shape + (field.shape[1],))
        out = torch.nn.functional.grid_sample(field, g.reshape(1, n, 1, 1, 3), mode="bilinear",
                                              padding_mode="border", align_corners=True)
        return out.reshape(field.shape[1], n).T.reshape(shape + (field.shape[1],))

    def s_at(self, g: torch.Tensor) -> torch.Tensor:
        """S at grid points (..., 3) -> (...)."""
        return self._sample(self.SO[:, :1], g)[..., 0]

    def o_at(self, g: torch.Tensor) -> torch.Tensor:
        """O at grid points (..., 3) -> (...)."""
        return self._sample(self.SO[:, 1:], g)[..., 0]

    def so_at(self, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """S and O at grid points (..., 3) -> two (...) tensors, one sampling pass."""
        so = self._sample(self.SO, g)
        return so[..., 0], so[..., 1]

    def normal_at(self, g: torch.Tensor) -> torch.Tensor:
        """Unit outward normals (world) (..., 3) at grid points (..., 3) (zero where the gradient vanishes)."""
        grad = self._sample(self.grad, g) @ self.R_tw  # task -> world (row vectors times R_tw = R_wt applied)
        return torch.nn.functional.normalize(grad, dim=-1, eps=1e-9)


SHALLOW_UNOBSERVED_TSDF = 0.25
"""Value of S at shallow unobserved voxels ('penalize' mode): free, about one voxel (on the default
grid) from a surface, so that trilinear samples between them and an observed surface stay small."""


def _ball_dilate(mask: torch.Tensor, radius_voxels: float) -> torch.Tensor:
    """Voxels (R, R, R) bool within ``radius_voxels`` (Euclidean, centre to centre) of a True voxel
    of ``mask``: an exact squared distance transform truncated at the radius, separable over the
    three axes (3 (2n + 1) shifted minima, n = floor(radius))."""
    n = int(math.floor(radius_voxels))
    if n < 1:
        return mask.clone()
    big = float(3 * (n + 1) ** 2)
    d2 = torch.where(mask, 0.0, big).to(torch.float32)
    R = mask.shape
    for axis in range(3):
        pad = [0, 0, 0, 0, 0, 0]
        pad[2 * (2 - axis)] = pad[2 * (2 - axis) + 1] = n  # F.pad lists the last axis first
        padded = torch.nn.functional.pad(d2[None, None], pad, value=big)[0, 0]
        out = d2
        for k in range(-n, n + 1):
            if k == 0:
                continue
            out = torch.minimum(out, padded.narrow(axis, n + k, R[axis]) + float(k * k))
        d2 = out
    return d2 <= radius_voxels**2 + 1e-6


def unobserved_classes(grid: GridTensors, deep_distance: float, hidden_distance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Split the grid's unobserved voxels (weight 0) into obstacles and the rest.

    Returns ``(observed, hidden)``, both (R, R, R) bool on the grid's device. An unobserved voxel
    with an observed free voxel (weight > 0, tsdf >= 0) within ``deep_distance`` metres is a
    *shadow* (the thin unobserved wedges beside objects). The others are *deep*: ``hidden`` (an
    obstacle) when an observed occupied voxel (tsdf < 0) lies within ``hidden_distance`` (inside
    an object or right behind a seen surface) or anywhere above it in its column (under a seen
    surface: the inside of an object standing on the table, however far from its seen faces,
    and the table itself). What is left is *remote*: deep unknown space with no seen surface
    near it or above it, i.e. outside the cameras' fields of view (above the scene at the edge of
    a close-up top view) or far inside a large shadow. Shadow and remote are not obstacles.
    Distances are Euclidean between voxel centres; columns run along the task frame's z (world up).
    """
    observed = grid.weight > 0
    occupied = observed & (grid.tsdf < 0)
    deep = ~observed & ~_ball_dilate(observed & (grid.tsdf >= 0), deep_distance / grid.voxel_size)
    under = torch.flip(torch.cummax(torch.flip(occupied.to(torch.int8), [2]), dim=2).values, [2]) > 0
    return observed, deep & (under | _ball_dilate(occupied, hidden_distance / grid.voxel_size))


def _fields(grid: GridTensors, config: GeometricDetectorConfig) -> _Fields:
    observed, deep = unobserved_classes(grid, config.deep_unobserved, config.hidden_distance)
    obs = observed.to(torch.float32)
    if config.unobserved == "occupied":
        S = torch.where(observed, grid.tsdf, -torch.ones_like(grid.tsdf))
    elif config.unobserved == "penalize":
        unobs = torch.where(deep, -torch.ones_like(grid.tsdf), torch.full_like(grid.tsdf, SHALLOW_UNOBSERVED_TSDF))
        S = torch.where(observed, grid.tsdf, unobs)
    else:
        raise ValueError(f"GeometricDetectorConfig.unobserved must be 'penalize' or 'occupied', got {config.unobserved!r}")
    gx, gy, gz = torch.gradient(S, spacing=grid.voxel_size)
    T_tw = grid.T_task_world()
    R = grid.resolution
    scale = 2.0 / ((R - 1) * grid.voxel_size)
    perm = np.array([[0, 0, 1], [0, 1, 0], [1, 0, 0]], dtype=np.float64)  # (i, j, k) -> (k, j, i)
    M = scale * perm @ T_tw[:3, :3]
    m = perm @ (T_tw[:3, 3] / grid.voxel_size - 0.5) * (2.0 / (R - 1)) - 1.0
    f32: dict[str, Any] = dict(dtype=torch.float32, device=grid.device)
    return _Fields(
        torch.stack([S, obs])[None].contiguous(), torch.stack([gx, gy, gz])[None].contiguous(),
        torch.as_tensor(M, **f32), torch.as_tensor(m, **f32), torch.as_tensor(T_tw[:3, :3], **f32), grid.trunc,
    )


def approach_directions(tilt_deg: tuple[float, ...], n_azimuth: int) -> NDArray[np.float64]:
    """Unit approach directions (M, 3), world: straight down first, then each tilt from straight
    down at ``n_azimuth`` azimuths (approach z = -cos(tilt))."""
    dirs = [np.array([0.0, 0.0, -1.0])]
    for tilt in tilt_deg:
        if tilt <= 0:
            continue
        th = math.radians(tilt)
        for k in range(n_azimuth):
            ph = 2 * math.pi * k / n_azimuth
            dirs.append(np.array([math.sin(th) * math.cos(ph), math.sin(th) * math.sin(ph), -math.cos(th)]))
    return np.stack(dirs)


def _as_generator(generator: torch.Generator | np.random.Generator | int | None) -> torch.Generator:
    if isinstance(generator, torch.Generator):
        return generator
    if isinstance(generator, np.random.Generator):
        return torch.Generator().manual_seed(int(generator.integers(0, 2**62)))
    return torch.Generator().manual_seed(0 if generator is None else int(generator))


class AntipodalDetector:
    """Geometric antipodal grasps on the TSDF; see the module docstring for the method.

    ``detect(volume, bbox, view_dir, generator) -> GraspSet`` (world frame, best first), with
    extras ``contacts`` (N, 2, 3) world (where the closing line through the centre meets the
    surface, -y side first; width = their distance + margin), ``antipodality``, ``patch``, ``clearance`` (metres),
    ``observed`` (N,) and ``approach_source`` (N,) int (0 top-down, 1 tilted, 2 view).
    """

    def __init__(self, config: GeometricDetectorConfig | None = None, gripper: GripperGeometry = PANDA_GRIPPER) -> None:
        self.config = config or GeometricDetectorConfig()
        self.gripper = gripper
        c = self.config
        if c.num_candidates < 1:
            raise ValueError(f"GeometricDetectorConfig.num_candidates must be >= 1, got {c.num_candidates}")
        if not 0.0 < c.friction_cone_deg < 90.0:
            raise ValueError(f"GeometricDetectorConfig.friction_cone_deg must be in (0, 90), got {c.friction_cone_deg}")
        if c.line_step <= 0:
            raise ValueError(f"GeometricDetectorConfig.line_step must be > 0, got {c.line_step}")
        self._dirs = approach_directions(c.tilt_deg, c.n_azimuth)
        if c.unobserved not in ("penalize", "occupied"):
            raise ValueError(f"GeometricDetectorConfig.unobserved must be 'penalize' or 'occupied', got {c.unobserved!r}")
        if c.unobserved_penalty < 0:
            raise ValueError(f"GeometricDetectorConfig.unobserved_penalty must be >= 0, got {c.unobserved_penalty}")
        self._finger_points, self._palm_points = self._collision_points()
        self.last_stats: dict[str, int] = {}
        """Candidates left after each stage of the latest :meth:`detect` call (why no grasp passed)."""

    # -- geometry ------------------------------------------------------------------------------
    def _collision_points(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Points in the grasp frame on both fingers opened to max width (P1, 3) and on the palm (P2, 3)."""
        g = self.gripper
        W = g.max_width
        xs = np.linspace(-g.finger_width / 2, g.finger_width / 2, 3)
        zs = np.linspace(g.finger_root_z, g.tip_offset, 7)
        pts = []
        for side in (1.0, -1.0):
            ys = side * np.array([W / 2, W / 2 + g.finger_thickness])
            pts.append(np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3))
        (cx, cy, cz), (hx, hy, hz) = g.palm_box()
        px = np.linspace(cx - hx, cx + hx, 4)
        py = np.linspace(cy - hy, cy + hy, 12)
        pz = np.linspace(cz + hz, cz - hz, 3)
        palm = np.stack(np.meshgrid(px, py, pz, indexing="ij"), -1).reshape(-1, 3)
        return np.concatenate(pts), palm

    # -- sampling ------------------------------------------------------------------------------
    def _sample(
        self, grid: GridTensors, fields: _Fields, bbox: Bbox, view_dir: NDArray | None, gen: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Candidate centres (N, 3) world, rotations (N, 3, 3) world, approach source (N,) long."""
        c = self.config
        N = c.num_candidates
        dev = grid.device
        lo = torch.as_tensor(bbox.lo, dtype=torch.float32)
        hi = torch.as_tensor(bbox.hi, dtype=torch.float32)
        # surface voxels of the target: observed, at or just behind a surface, centre in the bbox
        v = grid.voxel_size
        surf = (grid.weight > 0) & (grid.tsdf <= 0.0) & (grid.tsdf > -0.75)
        idx = torch.nonzero(surf).to(torch.float32).cpu()
        T_wt = torch.as_tensor(grid.T_world_task, dtype=torch.float32)
        pts = ((idx + 0.5) * v) @ T_wt[:3, :3].T + T_wt[:3, 3]
        pts = pts[((pts >= lo) & (pts <= hi)).all(1)]
        n_surf = int(round(N * c.surface_fraction)) if len(pts) else 0
        n_uni = N - n_surf
        centres = torch.empty((N, 3))
        normals = torch.zeros((N, 3))
        has_normal = torch.zeros(N, dtype=torch.bool)
        if n_surf:
            pick = torch.randint(len(pts), (n_surf,), generator=gen)
            p = pts[pick] + (torch.rand((n_surf, 3), generator=gen) - 0.5) * v
            n = fields.normal_at(fields.to_grid(p.to(dev))).cpu()
            depth = torch.rand(n_surf, generator=gen) * c.max_inward_offset
            centres[:n_surf] = p - n * depth[:, None]
            normals[:n_surf] = n
            has_normal[:n_surf] = n.norm(dim=1) > 0.5
        centres[n_surf:] = lo + torch.rand((n_uni, 3), generator=gen) * (hi - lo)

        # approach directions: [view?, top-down, tilted...] with the configured shares
        dirs = torch.as_tensor(self._dirs, dtype=torch.float32)
        n_tilt = len(dirs) - 1
        probs = [c.top_down_fraction] + [(1.0 - c.top_down_fraction) / max(n_tilt, 1)] * n_tilt
        source = [0] + [1] * n_tilt
        if view_dir is not None:
            vd = np.asarray(view_dir, dtype=np.float64).reshape(3)
            nv = np.linalg.norm(vd)
            if nv > 1e-9 and vd[2] / nv < 0.2:  # an approach from below the horizon is no use on a table
                dirs = torch.cat([torch.as_tensor(vd / nv, dtype=torch.float32)[None], dirs])
                probs = [c.view_fraction] + [p_ * (1.0 - c.view_fraction) for p_ in probs]
                source = [2] + source
        pr = torch.as_tensor(probs, dtype=torch.float64)
        choice = torch.multinomial(pr / pr.sum(), N, replacement=True, generator=gen)
        approach = dirs[choice]
        src = torch.as_tensor(source)[choice]

        # in-plane angles: uniform on [0, pi), or closing axis along the surface normal
        angle = torch.rand(N, generator=gen).to(torch.float64) * math.pi
        aligned = has_normal & (torch.rand(N, generator=gen) < c.normal_aligned_fraction)
        rot = rotation_from_view_angle(approach.numpy(), angle.numpy())
        if aligned.any():
            a = approach[aligned].to(torch.float64)
            n = normals[aligned].to(torch.float64)
            n_p = n - (n * a).sum(1, keepdim=True) * a
            ok = n_p.norm(dim=1) > 0.3  # normal nearly along the approach: no preferred axis
            y = torch.nn.functional.normalize(n_p, dim=1)
            rot0 = torch.as_tensor(rotation_from_view_angle(a.numpy(), np.zeros(len(a))))
            x0, y0 = rot0[:, :, 0], rot0[:, :, 1]
            ang = torch.remainder(torch.atan2(-(y * x0).sum(1), (y * y0).sum(1)), math.pi)
            ang = torch.where(ok, ang, angle[aligned])
            rot[aligned.numpy()] = rotation_from_view_angle(a.numpy(), ang.numpy())
        return centres.to(dev), torch.as_tensor(rot, dtype=torch.float32, device=dev), src.to(dev)

    # -- detection -----------------------------------------------------------------------------
    @torch.no_grad()
    def detect(
        self,
        volume: TSDFVolume | TSDFSnapshot,
        bbox: Bbox,
        view_dir: NDArray[np.floating] | None = None,
        generator: torch.Generator | np.random.Generator | int | None = None,
    ) -> GraspSet:
        """Grasps on the object in ``bbox`` (world) from the TSDF ``volume``, world frame, best first.

        ``view_dir`` (3,) is the world optical axis of the latest view (adds approaches along it);
        ``generator`` seeds the candidate sampling (same seed, same grasps).
        """
        grid = GridTensors.of(volume)
        fields = _fields(grid, self.config)
        centres, rot, src = self._sample(grid, fields, bbox, view_dir, _as_generator(generator))
        return self._evaluate(fields, centres, rot, src, bbox)

    @torch.no_grad()
    def score(
        self, volume: TSDFVolume | TSDFSnapshot, T_world_grasp: NDArray[np.floating], bbox: Bbox | None = None
    ) -> GraspSet:
        """Check and score given grasps: ``T_world_grasp`` (N, 4, 4) or (4, 4), world frame.

        Runs the same tests as :meth:`detect` on exactly these poses (no sampling; the contacts
        must lie in ``bbox`` grown by ``bbox_margin`` only when a bbox is given): the returned
        grasps are those that pass, re-centred between their contacts along the closing axis,
        best first; ``extras["index"]`` (K,) is each one's row in the input.
        """
        grid = GridTensors.of(volume)
        fields = _fields(grid, self.config)
        T = torch.as_tensor(np.asarray(T_world_grasp, dtype=np.float64).reshape(-1, 4, 4), dtype=torch.float32,
                            device=grid.device)
        src = torch.full((len(T),), -1, dtype=torch.long, device=grid.device)
        return self._evaluate(fields, T[:, :3, 3].contiguous(), T[:, :3, :3].contiguous(), src, bbox)

    def _evaluate(
        self, fields: _Fields, centres: torch.Tensor, rot: torch.Tensor, src: torch.Tensor, bbox: Bbox | None
    ) -> GraspSet:
        """Tests and score of candidates: centres (N, 3) world, rotations (N, 3, 3) world, approach
        source (N,); see the module docstring. Returns the passing grasps, best first."""
        c, g = self.config, self.gripper
        dev = centres.device
        index = torch.arange(len(centres), device=dev)
        W = g.max_width
        tol = c.contact_tolerance
        f32: dict[str, Any] = dict(dtype=torch.float32, device=dev)

        # 1. central closing line: the centre inside, the nearest free samples on both sides, the
        #    contacts (zero crossings) there on observed surface; re-centre between them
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
        shift = 0.5 * (yl + yr)[k1]
        half_w = 0.5 * width_c[k1]
        centres = centres[k1] + shift[:, None] * rot[k1, :, 1]
        rot, src, index = rot[k1], src[k1], index[k1]

        # 2. collision of the opened gripper at the re-centred pose: fingers, then the palm
        cg = fields.to_grid(centres)
        axes_g = fields.dir_to_grid(rot.transpose(1, 2))  # (N, 3 axes, 3) grid displacement per metre
        clearance = torch.full((len(centres),), float("inf"), **f32)
        unobs = torch.zeros((2, len(centres)), **f32)  # unobserved share of the finger / palm points
        alive = torch.arange(len(centres), device=dev)
        for part, P in enumerate((self._finger_points, self._palm_points)):
            Pt = torch.as_tensor(P, **f32)
            pts = cg[alive, None] + torch.einsum("pa,nag->npg", Pt, axes_g[alive])
            s_p, o_p = fields.so_at(pts)
            smin = s_p.amin(1) * fields.trunc if len(alive) else clearance[:0]
            clearance[alive] = torch.minimum(clearance[alive], smin)
            unobs[part, alive] = 1.0 - o_p.mean(1) if len(alive) else clearance[:0]
            alive = alive[smin >= c.min_clearance]
        centres, rot, src, half_w, obs_c, shift, cg, axes_g, clearance, unobs, index = (
            centres[alive], rot[alive], src[alive], half_w[alive], obs_c[alive], shift[alive], cg[alive],
            axes_g[alive], clearance[alive], unobs[:, alive], index[alive])

        # 3. closing sweep over the pad lines, the contact patch and its normals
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
        yax = rot[:, :, 1]
        cos_min = torch.minimum((n_r * yax).sum(1), -(n_l * yax).sum(1))
        theta = torch.arccos(cos_min.clamp(-1.0, 1.0))
        # the faces' tilt across the pad from where the pad lines meet them (robust where the
        # TSDF's gradient rounds a box's corner: a closing axis 30 deg off a face can show
        # averaged normals within the cone there, but not contact offsets that are level)
        theta = torch.maximum(theta, torch.maximum(_tilt(lx, y_r, in_r), _tilt(lx, -y_l, in_l)))
        fc = math.radians(c.friction_cone_deg)
        ok &= (theta <= fc) & in_r.any(1) & in_l.any(1)
        # the measures, each in [0, 1] (1 = best), then the score: a product of factors
        # 1 - weight * (1 - measure) (weights calibrated on SAPIEN, see the config)
        antipodality = (1.0 - (theta / fc) ** 4).clamp(0.0, 1.0)
        m_clear = (clearance / c.clearance_scale).clamp(0.0, 1.0)
        f_obs = ((obs_c - c.min_observed) / max(1.0 - c.min_observed, 1e-6)).clamp(0.0, 1.0)
        u_finger = 0.5 * (unobs[0] + u_sweep)
        tilt = torch.rad2deg(torch.arccos((-rot[:, 2, 2]).clamp(-1.0, 1.0)))
        side = ((tilt - c.side_approach_from_deg) / max(90.0 - c.side_approach_from_deg, 1e-6)).clamp(0.0, 1.0)
        ok &= (antipodality * patch * f_obs) > 0
        quality = ((1.0 - c.antipodality_weight * (1.0 - antipodality))
                   * (1.0 - c.patch_weight * (1.0 - patch))
                   * (1.0 - c.clearance_weight * (1.0 - m_clear))
                   * (1.0 - c.observed_weight * (1.0 - f_obs))
                   * (1.0 - c.side_approach_weight * side))
        if c.unobserved == "penalize":
            quality = quality * (1.0 - u_finger).clamp(0.0, 1.0) ** c.unobserved_penalty
        quality = quality.clamp(0.0, 1.0)
        width = (2.0 * half_w + c.width_margin).clamp(0.0, min(W, W_MAX))

        i3 = torch.nonzero(ok).squeeze(1)
        self.last_stats = {"candidates": len(keep), "closing_line": n_line, "observed_contacts": len(k1),
                           "collision_free": len(alive), "passed": len(i3)}
        order = i3[torch.argsort(-quality[i3], stable=True)]
        if c.max_grasps > 0:
            order = order[: c.max_grasps]
        contacts = torch.stack([centres[order] - half_w[order, None] * yax[order],
                                centres[order] + half_w[order, None] * yax[order]], 1)

        def np_(t: torch.Tensor) -> NDArray:
            return t.detach().cpu().numpy().astype(np.float64)

        return GraspSet(
            np_(centres[order]), np_(rot[order]), np_(width[order]), np_(quality[order]),
            {
                "contacts": np_(contacts),
                "antipodality": np_(antipodality[order]),
                "patch": np_(patch[order]),
                "clearance": np_(clearance[order]),
                "observed": np_(f_obs[order]),
                "unobserved": np_(u_finger[order]),
                "unobserved_fingers": np_(unobs[0, order]),
                "unobserved_palm": np_(unobs[1, order]),
                "unobserved_sweep": np_(u_sweep[order]),
                "approach_source": src[order].cpu().numpy().astype(np.int64),
                "shift": np_(shift[order]),
                "index": index[order].cpu().numpy().astype(np.int64),
            },
        )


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
