"""The render side of a :class:`~acevis.sim.world.SimWorld`: the table's and the objects' bodies in
the process's one render scene, the depth renderer behind them (SAPIEN's Vulkan camera, or the
open3d ray caster where no Vulkan device exists) and the segmentation labels.

Physics never sees these bodies: the world copies each object's physics pose onto its render body
before a frame (:meth:`RenderBodies.render`). Segmentation labels are 0 = nothing, 1 = table,
2 + i = ``obj_<i>`` (:data:`TABLE_LABEL`, :data:`OBJECT_LABEL0`).
"""

from __future__ import annotations

import warnings
from collections.abc import Collection, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import CameraIntrinsics, vertex_normals
from acevis.sim.engine import Engine
from acevis.sim.poses import to_sapien
from acevis.sim.render_raycast import MeshInstance, RaycastDepthRenderer

if TYPE_CHECKING:
    from acevis.sim.objects import SimObject

TABLE_LABEL = 1
OBJECT_LABEL0 = 2


class RenderBodies:
    """Render bodies + depth renderer of one world. ``name`` is the renderer in use ('vulkan' or
    'raycast'); ``table_mesh`` is (vertices, faces) of the table box in its frame ``T_world_table``."""

    def __init__(self, engine: Engine, want: str, table_mesh: tuple[NDArray, NDArray],
                 T_world_table: NDArray[np.float64]) -> None:
        import sapien

        self._sapien = sapien
        self.name = self._pick(engine, want)
        self._scene: Any = engine.render_scene
        self._table_mesh = table_mesh
        self._T_world_table = T_world_table
        self._table: tuple[Any, Any] | None = None
        self._vulkan: Any = None
        self._raycast: RaycastDepthRenderer | None = None
        if self.name == "vulkan":
            from acevis.sim.render_vulkan import VulkanDepthRenderer

            self._vulkan = VulkanDepthRenderer(self._scene)
            self._table = self._add_entity("table", *table_mesh, (0.6, 0.5, 0.4), T_world_table)
        else:
            self._raycast = RaycastDepthRenderer()
        self._entity_ids = np.zeros(0, dtype=np.int64)
        self._entity_labels = np.zeros(0, dtype=np.int32)

    @staticmethod
    def _pick(engine: Engine, want: str) -> str:
        if want == "raycast":
            return "raycast"
        if engine.can_render:
            return "vulkan"
        if want == "vulkan":
            raise RuntimeError(f"SimConfig.renderer='vulkan' but {engine.render_error}")
        warnings.warn(f"acevis.sim: falling back to the open3d ray-casting depth renderer: "
                      f"{engine.render_error}", RuntimeWarning, stacklevel=4)
        return "raycast"

    def _add_entity(self, name: str, vertices: NDArray, faces: NDArray, color: tuple[float, ...],
                    T_world: NDArray[np.float64]) -> tuple[Any, Any]:
        sapien = self._sapien
        mat = sapien.render.RenderMaterial(base_color=[*color, 1.0])
        shape = sapien.render.RenderShapeTriangleMesh(
            np.asarray(vertices, dtype=np.float32), np.asarray(faces, dtype=np.uint32),
            vertex_normals(vertices, faces), np.zeros((len(vertices), 2), dtype=np.float32), mat,
        )
        rb = sapien.render.RenderBodyComponent()
        rb.attach(shape)
        entity = sapien.Entity()
        entity.set_name(name)
        entity.add_component(rb)
        entity.set_pose(to_sapien(T_world))
        self._scene.add_entity(entity)
        return entity, rb

    # ------------------------------------------------------------------ bodies
    def add(self, obj: SimObject, T_world_obj: NDArray[np.float64]) -> None:
        """Give ``obj`` a render body at ``T_world_obj`` (Vulkan only: the ray caster reads meshes)."""
        if self._vulkan is None:
            return
        hue = (obj.label * 0.618) % 1.0
        obj.render_entity, obj.render_body = self._add_entity(
            obj.name, obj.shape.vertices, obj.shape.faces, (0.3 + 0.6 * hue, 0.4, 0.9 - 0.6 * hue), T_world_obj)

    def remove(self, obj: SimObject) -> None:
        if obj.render_entity is not None:
            self._scene.remove_entity(obj.render_entity)
            obj.render_entity = obj.render_body = None

    def reindex(self, objects: Sequence[SimObject]) -> None:
        """Rebuild the render-entity id -> segmentation label table after bodies came or went."""
        pairs = []
        if self._table is not None:
            pairs.append((self._table[0].per_scene_id, TABLE_LABEL))
        pairs += [(o.render_entity.per_scene_id, o.label) for o in objects if o.render_entity is not None]
        pairs.sort()
        self._entity_ids = np.array([p[0] for p in pairs], dtype=np.int64)
        self._entity_labels = np.array([p[1] for p in pairs], dtype=np.int32)

    def mesh_instances(self, objects: Sequence[SimObject], only: Collection[str] | None = None) -> list[MeshInstance]:
        """The table and ``objects`` (or just those named in ``only``) as meshes at their current
        poses, for :class:`~acevis.sim.render_raycast.RaycastDepthRenderer` or any other consumer."""
        v, f = self._table_mesh
        out = []
        if only is None or "table" in only:
            out.append(MeshInstance(TABLE_LABEL, v, f, self._T_world_table))
        for o in objects:
            if only is None or o.name in only:
                out.append(MeshInstance(o.label, o.shape.vertices, o.shape.faces, o.T_world_obj))
        return out

    # ------------------------------------------------------------------ frames
    def render(self, T_world_cam: NDArray[np.float64], intr: CameraIntrinsics, near: float, far: float,
               objects: Sequence[SimObject], only: Collection[str] | None,
               segmentation: bool) -> tuple[NDArray[np.float32], NDArray[np.int32]]:
        """Noise-free depth ``(H, W)`` float32 metres and labels ``(H, W)`` int32 (all 0 without
        ``segmentation``) from ``T_world_cam`` (4, 4), OpenCV axes; ``only`` draws just those bodies."""
        if self._vulkan is None:
            assert self._raycast is not None
            depth, labels = self._raycast.render(T_world_cam, intr, near, far, self.mesh_instances(objects, only))
            return depth, labels if segmentation else np.zeros(depth.shape, np.int32)
        hidden = []
        for o in objects:
            o.render_entity.set_pose(o.entity.get_pose())
            if only is not None and o.name not in only:
                hidden.append(o.render_body)
        if only is not None and "table" not in only and self._table is not None:
            hidden.append(self._table[1])
        for rb in hidden:
            rb.visibility = 0.0
        try:
            depth, ids = self._vulkan.render(T_world_cam, intr, near, far, segmentation)
        finally:
            for rb in hidden:
                rb.visibility = 1.0
        return depth, self._ids_to_labels(ids) if ids is not None else np.zeros(depth.shape, np.int32)

    def _ids_to_labels(self, ids: NDArray[np.int32]) -> NDArray[np.int32]:
        if not len(self._entity_ids):
            return np.zeros_like(ids)
        flat = ids.ravel().astype(np.int64)
        pos = np.clip(np.searchsorted(self._entity_ids, flat), 0, len(self._entity_ids) - 1)
        match = self._entity_ids[pos] == flat
        return np.where(match, self._entity_labels[pos], 0).reshape(ids.shape).astype(np.int32)

    def close(self, objects: Sequence[SimObject]) -> None:
        """Remove every render body (``objects``' and the table's) and the renderer (idempotent)."""
        for obj in objects:
            self.remove(obj)
        if self._vulkan is not None:
            self._vulkan.close()
            self._vulkan = None
        if self._table is not None:
            self._scene.remove_entity(self._table[0])
            self._table = None
        if self._raycast is not None:
            self._raycast.close()
            self._raycast = None


__all__ = ["OBJECT_LABEL0", "TABLE_LABEL", "RenderBodies"]
