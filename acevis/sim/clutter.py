"""Seeded "packed" clutter layouts (as VGN): upright objects, random yaw, no overlap (pure numpy).

:func:`sample_packed_layout` decides *what* goes *where* from a seed; :class:`acevis.sim.world.SimWorld`
then builds the bodies and lets physics settle them. The same seed always gives the same layout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from acevis.sim.shapes import ShapeSpec, sample_shape

PLACEMENT_GAP = 0.004
"""Minimum clearance between two footprints (m)."""


@dataclass(frozen=True)
class PlacedObject:
    """A shape and where it starts: ``xy`` (2,) world metres, ``yaw`` radians about +z; the body is
    dropped with its bottom ``drop_height`` above the table, or its centre placed at height ``z``
    when given. ``static``: a fixture that never moves (a shelf board, a wall), not a target."""

    name: str
    shape: ShapeSpec
    xy: NDArray[np.float64]
    yaw: float
    drop_height: float = 0.002
    z: float | None = None
    static: bool = False

    def initial_pose(self) -> NDArray[np.float64]:
        """``T_world_obj`` (4, 4) at the drop (or at ``z``)."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
        z = self.shape.height / 2 + self.drop_height if self.z is None else self.z
        T[:3, 3] = [self.xy[0], self.xy[1], z]
        return T

    def world_footprint(self) -> NDArray[np.float64]:
        """Footprint polygon (P, 2) in world xy."""
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        R = np.array([[c, -s], [s, c]])
        return self.shape.footprint @ R.T + self.xy


def polygons_overlap(a: NDArray[np.float64], b: NDArray[np.float64], gap: float = 0.0) -> bool:
    """Separating-axis test for convex polygons (P, 2), (Q, 2): True when closer than ``gap``."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.stack([edges[:, 1], -edges[:, 0]], 1)
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        pa, pb = a @ normals.T, b @ normals.T  # (P, E), (Q, E)
        separated = (pa.max(0) + gap <= pb.min(0)) | (pb.max(0) + gap <= pa.min(0))
        if np.any(separated):
            return False
    return True


def sample_packed_layout(
    rng: np.random.Generator,
    n_objects: int,
    center: NDArray[np.floating],
    size: float,
    tries_per_object: int = 30,
) -> list[PlacedObject]:
    """Place up to ``n_objects`` random shapes with random yaw, their footprints inside the square
    workspace (``center`` (2,), side ``size``) and at least :data:`PLACEMENT_GAP` apart.

    Each object gets ``tries_per_object`` random positions; a shape that fits nowhere is replaced
    by a new random shape (at most twice), so crowded draws may return fewer objects. Names are
    ``obj_0``, ``obj_1``, ... in placement order.
    """
    center = np.asarray(center, dtype=np.float64)
    lo, hi = center - size / 2, center + size / 2
    placed: list[PlacedObject] = []
    for _ in range(n_objects):
        for _shape_try in range(3):
            shape = sample_shape(rng)
            ok = False
            for _ in range(tries_per_object):
                yaw = float(rng.uniform(0, 2 * np.pi))
                cand = PlacedObject(f"obj_{len(placed)}", shape, np.zeros(2), yaw)
                fp0 = cand.world_footprint()
                # position so the whole footprint lies inside the workspace
                fmin, fmax = fp0.min(0), fp0.max(0)
                if np.any(fmax - fmin >= hi - lo):
                    break
                xy = rng.uniform(lo - fmin, hi - fmax)
                cand = PlacedObject(cand.name, shape, xy, yaw)
                fp = cand.world_footprint()
                if all(not polygons_overlap(fp, p.world_footprint(), PLACEMENT_GAP) for p in placed):
                    placed.append(cand)
                    ok = True
                    break
            if ok:
                break
    return placed
