"""A clutter object of the SAPIEN scene (:class:`SimObject`): shared by the world
(:mod:`acevis.sim.world`) and its render side (:mod:`acevis.sim.render_bodies`), which the world
imports, so it lives apart from both."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, transform_points
from acevis.sim.poses import from_sapien
from acevis.sim.shapes import ShapeSpec


@dataclass
class SimObject:
    """A clutter object: ``label`` in the segmentation, ``shape`` (mesh in the object frame), its
    physics ``entity``/``body`` and its ``render_entity`` in the render scene (None without one);
    ``static``: a fixture (shelf board, wall) that never moves and is never a target."""

    name: str
    label: int
    shape: ShapeSpec
    entity: Any
    body: Any
    render_entity: Any = None
    render_body: Any = None
    static: bool = False

    @property
    def T_world_obj(self) -> NDArray[np.float64]:
        """Current pose (4, 4)."""
        return from_sapien(self.entity.get_pose())

    def world_vertices(self) -> NDArray[np.float64]:
        """Mesh vertices (V, 3) in the world at the current pose."""
        return transform_points(self.T_world_obj, self.shape.vertices)

    def bbox(self) -> Bbox:
        """Axis-aligned world bounding box of the mesh at the current pose."""
        v = self.world_vertices()
        return Bbox.from_arrays(v.min(0), v.max(0))
