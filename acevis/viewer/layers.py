"""The 3D scene: one toggleable layer per kind of thing an episode holds, redrawn per step.

Only ``server.scene`` is used, so the layers can draw into a prefixed scene (the comparison,
:mod:`acevis.viewer.compare`). Every layer lives under its own root node ``/<layer>`` (a frame without axes); toggling a layer
sets that root's visibility, so hidden layers still update and reappear in sync. Geometry derived
from a step (TSDF mesh, voxels, fused cloud) is cached per (episode, step), so scrubbing back and
forth only re-sends it. :attr:`SceneLayers.drawn` says what each layer currently shows (counts,
poses): the app's status line and the tests read it.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox
from acevis.core.records import StepRecord
from acevis.record.encoding import SURFACE_BAND, surface_mesh, surface_voxels
from acevis.viewer import colormaps as cm
from acevis.viewer.episodes import ViewerEpisode
from acevis.viewer.shapes import (
    UNIT_BOX_FACES,
    UNIT_BOX_VERTICES,
    bbox_segments,
    cube_segments,
    frustum_params,
    fused_cloud,
    gripper_boxes,
    gripper_mesh,
    pose_to_viser,
)


@dataclass(frozen=True)
class Layer:
    name: str
    label: str
    default: bool
    hint: str


LAYERS: tuple[Layer, ...] = (
    Layer("objects", "scene objects", True, "ground-truth object meshes (simulated episodes only)"),
    Layer("bbox", "target bbox", True, "the target's box (orange) and the TSDF cube (grey)"),
    Layer("tsdf_mesh", "TSDF surface", True, "zero level set of the fused TSDF (marching cubes)"),
    Layer("tsdf_voxels", "near-surface voxels", False, "observed voxels with |tsdf| < 0.5, coloured by tsdf"),
    Layer("cloud", "fused point cloud", False, "depth images of all views so far, back-projected"),
    Layer("cameras", "cameras", True, "the camera at each step; the current one shows its depth image"),
    Layer("candidates", "candidate views", True, "views the policy scored, coloured by score; magenta = chosen"),
    Layer("grasps", "predicted grasps", True, "grasps on the current TSDF, coloured by quality (red 0 .. yellow .. green 1)"),
    Layer("best_grasp", "best grasp", True, "the step's best grasp (cyan)"),
    Layer("executed", "executed grasp", True, "the grasp executed at the end, green = success, red = failure"),
)
LAYER_NAMES = tuple(layer.name for layer in LAYERS)

FRUSTUM_SCALE = 0.03
"""Size of drawn camera frustums (metres, viser's frustum scale)."""


class GeometryCache(OrderedDict[Any, Any]):
    """Geometry derived from steps (mesh, voxels, cloud) by ``(episode key, step, kind)``, the
    ``size`` most recent; thread-safe, so every browser's session can share one (a second tab on a
    step pays only the re-send)."""

    def __init__(self, size: int) -> None:
        super().__init__()
        self.size = size
        self._guard = threading.Lock()

    def get_or(self, key: Any, make: Callable[[], Any]) -> Any:
        with self._guard:
            if key in self:
                self.move_to_end(key)
                return self[key]
        val = make()  # outside the lock: two sessions may both compute a new step once
        with self._guard:
            self[key] = val
            while len(self) > self.size:
                self.popitem(last=False)
        return val


class SceneLayers:
    """Draws episodes and their steps into a viser server's scene (see module docstring).

    ``on_candidate_click(k)`` is called when a candidate frustum is clicked in the browser;
    ``cache``: the step geometry cache to use (shared by the app's sessions; default its own).
    """

    def __init__(self, server: Any, on_candidate_click: Callable[[int], None] | None = None,
                 max_grasps: int = 25, cache: GeometryCache | None = None) -> None:
        self.server = server
        self.scene = server.scene
        self.on_candidate_click = on_candidate_click
        self.max_grasps = max_grasps
        self.visible: dict[str, bool] = {layer.name: layer.default for layer in LAYERS}
        self.roots = {name: self.scene.add_frame(f"/{name}", show_axes=False, visible=self.visible[name])
                      for name in LAYER_NAMES}
        self._handles: dict[str, list[Any]] = {name: [] for name in LAYER_NAMES}
        self._cache = cache if cache is not None else GeometryCache(64)
        self._lock = threading.RLock()
        self.drawn: dict[str, dict[str, Any]] = {name: {} for name in LAYER_NAMES}
        self.episode_key: str | None = None
        self.step_index: int | None = None
        self.scene.set_up_direction("+z")
        # no shadows: they cost a second render pass, which a software-rendered page (no GPU) feels;
        # no environment map: image-based lighting of every pixel made each frame of the sample
        # scene cost seconds under SwiftShader (the page re-renders once a second even when idle)
        self.scene.configure_default_lights(enabled=True, cast_shadow=False)
        self.scene.configure_environment_map(None)
        # ... and a cheap sky/ground light in its place (three.js' hemisphere light points along its
        # +y: turned to the world's +z)
        h = float(np.sqrt(0.5))
        self.scene.add_light_hemisphere("/lights/sky", sky_color=(255, 255, 255), ground_color=(110, 110, 120),
                                        intensity=1.6, wxyz=(h, h, 0.0, 0.0))
        self.scene.add_grid("/ground", width=1.0, height=1.0, cell_size=0.05, section_size=0.25,
                            plane="xy", position=(0.45, 0.0, 0.0), shadow_opacity=0.0)

    # -- visibility -----------------------------------------------------------------------------
    def set_visible(self, name: str, on: bool) -> None:
        if name not in self.roots:
            raise KeyError(f"unknown layer {name!r}; layers: {', '.join(LAYER_NAMES)}")
        self.visible[name] = bool(on)
        self.roots[name].visible = bool(on)

    # -- helpers --------------------------------------------------------------------------------
    def _clear(self, name: str) -> None:
        for h in self._handles[name]:
            try:
                h.remove()
            except Exception:  # already replaced or removed
                pass
        self._handles[name] = []
        self.drawn[name] = {}

    def _keep(self, name: str, handle: Any) -> Any:
        self._handles[name].append(handle)
        return handle

    # -- episode-level layers -------------------------------------------------------------------
    def show_episode(self, ep: ViewerEpisode) -> None:
        """Draw what does not change over the episode (objects, bbox); clear the step layers."""
        with self._lock:
            for name in LAYER_NAMES:
                self._clear(name)
            self.episode_key, self.step_index = ep.key, None
            if ep.start is None:
                return
            setup = ep.start.setup
            outlined = 0
            for i, obj in enumerate(setup.scene):
                q, t = pose_to_viser(obj.T_world_obj)
                name = f"/objects/{i:02d}_{_safe(obj.name)}"
                if is_backdrop(obj.vertices):
                    # the table: a translucent mesh over the whole view costs a software-rendered
                    # page seconds per frame; its outline says as much
                    lo, hi = obj.vertices.min(0), obj.vertices.max(0)
                    self._keep("objects", self.scene.add_line_segments(
                        name, bbox_segments(Bbox(tuple(lo), tuple(np.maximum(hi, lo + 1e-4)))), cm.OBJECT_RGB, thickness=0.001, wxyz=q, position=t))
                    outlined += 1
                    continue
                color = cm.TARGET_RGB if obj.is_target else cm.OBJECT_RGB
                self._keep("objects", self.scene.add_mesh_simple(
                    name, obj.vertices, obj.faces, color=color,
                    opacity=0.55 if obj.is_target else 0.35, wxyz=q, position=t, cast_shadow=False,
                    receive_shadow=False))
            self.drawn["objects"] = {"count": len(setup.scene), "outlined": outlined}
            self._keep("bbox", self.scene.add_line_segments(
                "/bbox/target", bbox_segments(setup.target_bbox), cm.TARGET_RGB, thickness=0.0015))
            self.drawn["bbox"] = {"lower": list(setup.target_bbox.lower), "upper": list(setup.target_bbox.upper)}

    def clear(self) -> None:
        """Remove everything this object drew (its layer roots stay)."""
        with self._lock:
            for name in LAYER_NAMES:
                self._clear(name)
            self.episode_key, self.step_index = None, None

    # -- step-level layers ----------------------------------------------------------------------
    def show_step(self, ep: ViewerEpisode, i: int, selected: int | None = None) -> None:
        """Draw step ``i`` of ``ep``; ``selected`` is the candidate picked in the GUI (outlined)."""
        with self._lock:
            if ep.key != self.episode_key:
                self.show_episode(ep)
            if not ep.steps:
                return
            i = max(0, min(int(i), ep.n_steps - 1))
            rec = ep.steps[i]
            self.step_index = i
            self._draw_tsdf(ep, i, rec)
            self._draw_cloud(ep, i)
            self._draw_cameras(ep, i)
            self._draw_candidates(rec, selected)
            self._draw_grasps(rec)
            self._draw_executed(ep, i)

    def _draw_tsdf(self, ep: ViewerEpisode, i: int, rec: StepRecord) -> None:
        snap = rec.tsdf

        def mesh() -> tuple[NDArray[np.float32], NDArray[np.int32]]:
            m = surface_mesh(snap, with_normals=False)
            return m.vertices, m.faces

        def voxels() -> tuple[NDArray[np.float32], NDArray[np.uint8]]:
            pts, vals = surface_voxels(snap)
            return pts, cm.apply(vals, -SURFACE_BAND, SURFACE_BAND, "coolwarm")

        verts, faces = self._cache.get_or((ep.key, i, "mesh"), mesh)
        self._clear("tsdf_mesh")
        if len(faces):
            self._keep("tsdf_mesh", self.scene.add_mesh_simple(
                "/tsdf_mesh/surface", verts, faces, color=cm.TSDF_SURFACE_RGB, side="double", flat_shading=False,
                cast_shadow=False, receive_shadow=False))
        self.drawn["tsdf_mesh"] = {"vertices": int(len(verts)), "faces": int(len(faces))}
        self._keep("tsdf_mesh", self.scene.add_line_segments(
            "/tsdf_mesh/cube", cube_segments(snap.T_world_task, snap.size), (160, 160, 160), thickness=0.0008))
        pts, cols = self._cache.get_or((ep.key, i, "voxels"), voxels)
        self._clear("tsdf_voxels")
        if len(pts):
            self._keep("tsdf_voxels", self.scene.add_point_cloud(
                "/tsdf_voxels/points", pts, cols, point_size=snap.voxel_size * 0.7, point_shape="square",
                precision="float32", point_shading="flat"))
        self.drawn["tsdf_voxels"] = {"points": int(len(pts)),
                                     "observed": int((snap.weight > 0).sum())}

    def _draw_cloud(self, ep: ViewerEpisode, i: int) -> None:
        def make() -> tuple[NDArray[np.float32], NDArray[np.intp]]:
            snap = ep.steps[i].tsdf
            lo = snap.origin - 0.1
            hi = snap.origin + snap.size + 0.1
            obs = [s.observation for s in ep.steps[: i + 1]]
            return fused_cloud([o.depth for o in obs], [o.intrinsics for o in obs], [o.T_world_cam for o in obs],
                               lo, hi, max_points=50_000)

        pts, src = self._cache.get_or((ep.key, i, "cloud"), make)
        self._clear("cloud")
        if len(pts):
            cols = _tab10(src)
            self._keep("cloud", self.scene.add_point_cloud(
                "/cloud/points", pts, cols, point_size=0.0018, point_shape="circle", precision="float32"))
        self.drawn["cloud"] = {"points": int(len(pts)), "views": int(i + 1)}

    def _draw_cameras(self, ep: ViewerEpisode, i: int) -> None:
        self._clear("cameras")
        positions = []
        for j, s in enumerate(ep.steps[: i + 1]):
            obs = s.observation
            fov, aspect = frustum_params(obs.intrinsics)
            q, t = pose_to_viser(obs.T_world_cam)
            positions.append(t)
            current = j == i
            image = None
            if current:
                image = cm.depth_rgb(obs.depth)
                if image.shape[0] > 240:
                    f = int(np.ceil(image.shape[0] / 240))
                    image = image[::f, ::f]
            self._keep("cameras", self.scene.add_camera_frustum(
                f"/cameras/step_{j:02d}", fov=fov, aspect=aspect, scale=FRUSTUM_SCALE * (1.3 if current else 1.0),
                color=(20, 20, 20) if current else (110, 110, 110), image=image, wxyz=q, position=t,
                thickness=0.002 if current else 0.001, cast_shadow=False, receive_shadow=False))
        if len(positions) > 1:
            p = np.asarray(positions)
            self._keep("cameras", self.scene.add_line_segments(
                "/cameras/path", np.stack([p[:-1], p[1:]], 1), (60, 60, 60), thickness=0.001))
        cur = ep.steps[i].observation.T_world_cam
        self.drawn["cameras"] = {"count": len(positions), "current_position": [float(v) for v in cur[:3, 3]]}

    def _draw_candidates(self, rec: StepRecord, selected: int | None) -> None:
        self._clear("candidates")
        cands = rec.candidates
        if not cands:
            self.drawn["candidates"] = {"count": 0, "chosen": None}
            return
        scores = np.array([c.score for c in cands], np.float64)
        reach = np.array([c.reachable for c in cands], bool)
        lo, hi = cm.score_range(scores, reach)
        colors = cm.score_colors(scores, reach, lo, hi)
        fov, aspect = frustum_params(rec.observation.intrinsics)
        poses = np.stack([c.T_world_cam for c in cands])
        qs, ts = pose_to_viser(poses)
        for k in range(len(cands)):
            chosen = k == rec.chosen
            color = cm.CHOSEN_RGB if chosen else tuple(int(v) for v in colors[k])
            h = self._keep("candidates", self.scene.add_camera_frustum(
                f"/candidates/view_{k:02d}", fov=fov, aspect=aspect,
                scale=FRUSTUM_SCALE * (1.25 if chosen or k == selected else 0.9), color=color,
                thickness=0.0025 if chosen or k == selected else 0.0012, wxyz=qs[k], position=ts[k],
                variant="filled" if k == selected else "wireframe", cast_shadow=False, receive_shadow=False))
            if self.on_candidate_click is not None:
                h.on_click(_click_cb(self.on_candidate_click, k))
        if rec.chosen is not None:
            self._keep("candidates", self.scene.add_label(
                "/candidates/chosen_label", f"next view {rec.chosen} · score {scores[rec.chosen]:.3g}",
                position=ts[rec.chosen] + np.array([0.0, 0.0, 0.03]), font_screen_scale=0.7))
        self.drawn["candidates"] = {"count": len(cands), "chosen": rec.chosen, "selected": selected,
                                    "score_range": (lo, hi)}

    def recolour_candidates(self, rec: StepRecord, scores: NDArray[np.float64], what: str) -> bool:
        """Colour the drawn candidate frustums of ``rec`` by ``scores`` (K,) instead of the recorded
        scores (the chosen one stays magenta); False when the counts differ (nothing changed)."""
        reach = np.array([c.reachable for c in rec.candidates], bool)
        if len(scores) != len(reach) or not len(reach):
            return False
        lo, hi = cm.score_range(scores, reach)
        colors = cm.score_colors(scores, reach, lo, hi)
        for k in range(len(reach)):
            h = self.scene.get_handle_by_name(f"/candidates/view_{k:02d}")
            if h is not None and k != rec.chosen:
                h.color = tuple(int(v) for v in colors[k])
        self.drawn["candidates"].update(coloured_by=what, score_range=(lo, hi))
        return True

    def _draw_grasps(self, rec: StepRecord) -> None:
        self._clear("grasps")
        self._clear("best_grasp")
        g = rec.grasps
        if len(g):
            order = np.argsort(-g.qualities, kind="stable")[: self.max_grasps]
            boxes = gripper_boxes(g.poses[order], g.widths[order], thin=0.45)
            colors = cm.quality_colors(g.qualities[order])[boxes.owner]
            self._keep("grasps", self.scene.add_batched_meshes_simple(
                "/grasps/grippers", UNIT_BOX_VERTICES, UNIT_BOX_FACES, batched_wxyzs=boxes.wxyz,
                batched_positions=boxes.positions, batched_scales=boxes.scales, batched_colors=colors,
                cast_shadow=False, receive_shadow=False))
            self.drawn["grasps"] = {"count": int(len(order)), "total": int(len(g)),
                                    "max_quality": float(g.qualities.max())}
        else:
            self.drawn["grasps"] = {"count": 0, "total": 0}
        if rec.best_grasp is not None and len(g):
            best = g[rec.best_grasp]
            v, f = gripper_mesh(best.pose, best.width)
            self._keep("best_grasp", self.scene.add_mesh_simple(
                "/best_grasp/gripper", v, f, color=cm.BEST_GRASP_RGB, cast_shadow=False, receive_shadow=False))
            self._keep("best_grasp", self.scene.add_label(
                "/best_grasp/label", f"best q {best.quality:.2f}", position=best.center - best.approach * 0.07,
                font_screen_scale=0.7))
            self.drawn["best_grasp"] = {"quality": float(best.quality), "center": [float(x) for x in best.center]}

    def _draw_executed(self, ep: ViewerEpisode, i: int) -> None:
        self._clear("executed")
        end = ep.end
        if end is None or i != ep.n_steps - 1:
            return
        self.drawn["executed"] = {"outcome": end.outcome.value}
        if end.executed_grasp is None:
            return
        gr = end.executed_grasp
        color = cm.outcome_color(end.outcome.value)
        v, f = gripper_mesh(gr.pose, gr.width, thin=1.2)
        self._keep("executed", self.scene.add_mesh_simple(
            "/executed/gripper", v, f, color=color, opacity=0.8, cast_shadow=False, receive_shadow=False))
        self._keep("executed", self.scene.add_label(
            "/executed/label", f"executed: {end.outcome.value.replace('_', ' ')}",
            position=gr.center - gr.approach * 0.09, font_screen_scale=0.8))
        self.drawn["executed"]["quality"] = float(gr.quality)


BACKDROP_EXTENT = 0.4
"""Scene objects wider than this (metres) are the backdrop (the table): drawn as an outline."""


def is_backdrop(vertices: NDArray[np.floating]) -> bool:
    """Whether an object with ``vertices`` (V, 3) is the backdrop (see :data:`BACKDROP_EXTENT`)."""
    v = np.asarray(vertices)
    return bool(len(v)) and float((v.max(0) - v.min(0))[:2].max()) > BACKDROP_EXTENT


def _click_cb(fn: Callable[[int], None], k: int) -> Callable[[Any], None]:
    def cb(_event: Any) -> None:
        fn(k)

    return cb


_TAB10 = np.array([[31, 119, 180], [255, 127, 14], [44, 160, 44], [214, 39, 40], [148, 103, 189],
                   [140, 86, 75], [227, 119, 194], [127, 127, 127], [188, 189, 34], [23, 190, 207]], np.uint8)


def _tab10(idx: NDArray[np.intp]) -> NDArray[np.uint8]:
    return _TAB10[np.asarray(idx) % len(_TAB10)]


def _safe(name: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in name)[:40] or "object"
