""":class:`AntipodalDetector`: the stages of :mod:`acevis.core.antipodal` run in order, the
survivors returned as a :class:`~acevis.core.grasp.GraspSet` with how many passed each stage."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.antipodal import stages
from acevis.core.antipodal.candidates import Candidates, StageCounts
from acevis.core.antipodal.config import GeometricDetectorConfig
from acevis.core.antipodal.fields import Fields, build_fields
from acevis.core.antipodal.sampling import approach_directions, as_generator, sample_candidates
from acevis.core.geometry import Bbox
from acevis.core.grasp import GraspSet
from acevis.core.gripper import PANDA_GRIPPER, GripperGeometry
from acevis.core.raycast import GridTensors
from acevis.core.tsdf import TSDFSnapshot, TSDFVolume


@dataclass
class Detection:
    """The grasps that passed (world frame, best first) and how many candidates each stage kept."""

    grasps: GraspSet
    counts: StageCounts


class AntipodalDetector:
    """Geometric antipodal grasps on the TSDF; see :mod:`acevis.core.antipodal` for the method.

    ``detect(volume, bbox, view_dir, generator) -> GraspSet`` (world frame, best first), with
    extras ``contacts`` (N, 2, 3) world (where the closing line through the centre meets the
    surface, -y side first; width = their distance + margin), ``antipodality``, ``patch``,
    ``clearance`` (metres), ``observed`` (N,) and ``approach_source`` (N,) int (0 top-down,
    1 tilted, 2 view). :meth:`detect_with_counts` / :meth:`score_with_counts` also say how many
    candidates each stage kept (:class:`StageCounts`).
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

    # -- the two entry points ------------------------------------------------------------------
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
        return self.detect_with_counts(volume, bbox, view_dir, generator).grasps

    def score(
        self, volume: TSDFVolume | TSDFSnapshot, T_world_grasp: NDArray[np.floating], bbox: Bbox | None = None
    ) -> GraspSet:
        """Check and score given grasps: ``T_world_grasp`` (N, 4, 4) or (4, 4), world frame.

        Runs the same tests as :meth:`detect` on exactly these poses (no sampling; the contacts
        must lie in ``bbox`` grown by ``bbox_margin`` only when a bbox is given): the returned
        grasps are those that pass, re-centred between their contacts along the closing axis,
        best first; ``extras["index"]`` (K,) is each one's row in the input.
        """
        return self.score_with_counts(volume, T_world_grasp, bbox).grasps

    @torch.no_grad()
    def detect_with_counts(
        self,
        volume: TSDFVolume | TSDFSnapshot,
        bbox: Bbox,
        view_dir: NDArray[np.floating] | None = None,
        generator: torch.Generator | np.random.Generator | int | None = None,
    ) -> Detection:
        """:meth:`detect`, with how many candidates each stage kept."""
        grid = GridTensors.of(volume)
        fields = build_fields(grid, self.config)
        cand = sample_candidates(grid, fields, self.config, self._dirs, bbox, view_dir, as_generator(generator))
        return self._run(fields, cand, bbox)

    @torch.no_grad()
    def score_with_counts(
        self, volume: TSDFVolume | TSDFSnapshot, T_world_grasp: NDArray[np.floating], bbox: Bbox | None = None
    ) -> Detection:
        """:meth:`score`, with how many of the given poses each stage kept."""
        grid = GridTensors.of(volume)
        fields = build_fields(grid, self.config)
        T = torch.as_tensor(np.asarray(T_world_grasp, dtype=np.float64).reshape(-1, 4, 4), dtype=torch.float32,
                            device=grid.device)
        n = len(T)
        cand = Candidates(T[:, :3, 3].contiguous(), T[:, :3, :3].contiguous(),
                          torch.full((n,), -1, dtype=torch.long, device=grid.device),
                          torch.arange(n, device=grid.device))
        return self._run(fields, cand, bbox)

    # -- stages 2-5 ----------------------------------------------------------------------------
    def _run(self, fields: Fields, cand: Candidates, bbox: Bbox | None) -> Detection:
        """Stages 2-5 on ``cand``; the passing grasps best first (at most ``max_grasps``)."""
        c, W = self.config, self.gripper.max_width
        n0 = len(cand)
        cand, n_line = stages.closing_line(fields, cand, c, W, bbox)
        n_observed = len(cand)
        cand = stages.collision(fields, cand, c, self._finger_points, self._palm_points)
        sweep = stages.closing_sweep(fields, cand, c, W)
        sc = stages.score(cand, sweep, c, W)

        passed = torch.nonzero(sc.ok).squeeze(1)
        counts = StageCounts(n0, n_line, n_observed, len(cand), len(passed))
        order = passed[torch.argsort(-sc.quality[passed], stable=True)]
        if c.max_grasps > 0:
            order = order[: c.max_grasps]
        half_w, yax = cand.need("half_w"), cand.rot[:, :, 1]
        centres = cand.centres
        contacts = torch.stack([centres[order] - half_w[order, None] * yax[order],
                                centres[order] + half_w[order, None] * yax[order]], 1)

        def np_(t: torch.Tensor) -> NDArray:
            return t.detach().cpu().numpy().astype(np.float64)

        grasps = GraspSet(
            np_(centres[order]), np_(cand.rot[order]), np_(sc.width[order]), np_(sc.quality[order]),
            {
                "contacts": np_(contacts),
                "antipodality": np_(sc.antipodality[order]),
                "patch": np_(sweep.patch[order]),
                "clearance": np_(cand.need("clearance")[order]),
                "observed": np_(sc.observed[order]),
                "unobserved": np_(sc.unobserved[order]),
                "unobserved_fingers": np_(cand.need("unobserved_fingers")[order]),
                "unobserved_palm": np_(cand.need("unobserved_palm")[order]),
                "unobserved_sweep": np_(sweep.unobserved_sweep[order]),
                "approach_source": cand.src[order].cpu().numpy().astype(np.int64),
                "shift": np_(cand.need("shift")[order]),
                "index": cand.index[order].cpu().numpy().astype(np.int64),
            },
        )
        return Detection(grasps, counts)
