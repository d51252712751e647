"""Interactive view scoring: set a query view (drag a camera gizmo, or take the browser's camera)
and ask a scorer what the policy would imagine from there, or re-score every candidate view of
the step.

The query camera is the depth camera of the step (its intrinsics); only its pose comes from the
gizmo or the browser. Viser's cameras follow OpenCV axes (+z forward, +y down) like acevis, so
the browser camera's ``(wxyz, position)`` is ``T_world_cam`` as it is.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.core.geometry import Bbox, look_at
from acevis.core.records import StepRecord
from acevis.viewer import colormaps as cm
from acevis.viewer.panels import IMAGE_HEIGHT
from acevis.viewer.scoring import ScoreResult, ViewResult, ViewScorer
from acevis.viewer.shapes import frustum_params, gripper_mesh, pose_to_viser, viser_to_pose


@dataclass
class StepContext:
    """What the panel needs from the app about the step on screen."""

    key: Any
    """Cache key of the step (episode id, step index)."""
    record: StepRecord
    bbox: Bbox


@dataclass
class RescoreRow:
    """One candidate in a "score all candidates" table."""

    index: int
    reachable: bool
    recorded: float
    scores: dict[str, float]


class ImaginePanel:
    """The "Imagine" tab (see module docstring).

    ``context()`` returns the step on screen (None when nothing is loaded). Results are kept in
    :attr:`last_query` and :attr:`last_rescore` (what the tests and the benchmark read).
    """

    def __init__(self, server: Any, gui: Any, scorers: list[ViewScorer], notes: list[str],
                 context: Callable[[], StepContext | None]) -> None:
        self.server = server
        self.scene = server.scene
        self.scorers = list(scorers)
        self.context = context
        self._lock = threading.Lock()
        self.last_query: ScoreResult | None = None
        self.last_rescore: list[RescoreRow] | None = None
        self.query_T: NDArray[np.float64] | None = None
        self.busy = False
        self.last_timing: dict[str, float] = {}
        """perf_counter() stamps of the last run: "received" (callback entered), "shown" (results
        handed to viser)."""

        names = [s.label for s in self.scorers] or ["(no scorer available)"]
        gui.add_markdown("Drag the yellow camera, or use your browser's view, then **imagine**: the model "
                         "scores that view on this step's TSDF.")
        self.scorer = gui.add_dropdown("scorer", names, initial_value=names[0],
                                       hint="what scores the query view")
        self.scorer.disabled = len(self.scorers) <= 1
        if notes:
            gui.add_markdown("  \n".join(f"*{n}*" for n in notes))
        self.use_camera = gui.add_button("use my browser camera", icon="camera",
                                         hint="set the query view to the 3D view's camera")
        self.reset_view = gui.add_button("query = chosen view", icon="target",
                                         hint="put the query camera on the step's chosen (or current) view")
        self.imagine_btn = gui.add_button("imagine", icon="sparkles", color="yellow",
                                          disabled=not self.scorers, hint="imagine from the query view")
        self.auto = gui.add_checkbox("imagine when the gizmo is released", initial_value=True)
        self.result = gui.add_markdown("")
        blank = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
        self.depth_img = gui.add_image(blank, label="imagined depth (query)", format="png")
        self.quality_img = gui.add_image(blank, label="quality map (query)", format="png")
        gui.add_divider()
        self.rescore_btn = gui.add_button("score all candidates", icon="list-numbers",
                                          disabled=not self.scorers,
                                          hint="re-run the NBV scoring on this step's candidate views")
        self.with_ig = gui.add_checkbox("also information gain (breyer-ig)", initial_value=True,
                                        visible=any(s.name == "breyer-ig" for s in self.scorers)
                                        and any(s.name != "breyer-ig" for s in self.scorers))
        self.table = gui.add_markdown("")

        self.gizmo = self.scene.add_transform_controls("/query/gizmo", scale=0.07, line_width=2.0,
                                                       depth_test=False, visible=True)
        self.frustum: Any = None
        self.gizmo.on_update(self._on_gizmo)
        self.use_camera.on_click(self._on_use_camera)
        self.reset_view.on_click(lambda _e: self.reset_query())
        self.imagine_btn.on_click(lambda _e: self._run_safely(self.imagine))
        self.rescore_btn.on_click(lambda _e: self._run_safely(self.score_candidates))

    # -- the query pose --------------------------------------------------------------------------
    def set_query(self, T_world_cam: NDArray[np.floating], move_gizmo: bool = True) -> None:
        """Set the query camera pose ``T_world_cam`` (4, 4), OpenCV axes."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        self.query_T = T
        if move_gizmo:
            q, t = pose_to_viser(T)
            self.gizmo.wxyz, self.gizmo.position = q, t
        ctx = self.context()
        if ctx is not None and self.frustum is None:
            fov, aspect = frustum_params(ctx.record.observation.intrinsics)
            self.frustum = self.scene.add_camera_frustum(
                "/query/gizmo/frustum", fov=fov, aspect=aspect, scale=0.04, color=cm.QUERY_RGB,
                thickness=0.003, variant="filled", cast_shadow=False, receive_shadow=False)

    def reset_query(self) -> None:
        """Query = the step's chosen next view, else its camera, else a view above the bbox."""
        ctx = self.context()
        if ctx is None:
            return
        rec = ctx.record
        if rec.chosen_view is not None:
            self.set_query(rec.chosen_view.T_world_cam)
        elif rec.observation is not None:
            self.set_query(rec.observation.T_world_cam)
        else:
            c = ctx.bbox.center
            self.set_query(look_at(c + np.array([0.0, -0.2, 0.3]), c))

    def _on_gizmo(self, event: Any) -> None:
        self.query_T = viser_to_pose(self.gizmo.wxyz, self.gizmo.position)
        if getattr(event, "phase", "end") == "end" and self.auto.value and self.scorers:
            self._run_safely(self.imagine)

    def _on_use_camera(self, event: Any) -> None:
        client = getattr(event, "client", None)
        if client is None:
            return
        cam = client.camera
        self.set_query(viser_to_pose(cam.wxyz, cam.position))
        if self.auto.value and self.scorers:
            self._run_safely(self.imagine)

    # -- running scorers -------------------------------------------------------------------------
    def _scorer(self) -> ViewScorer:
        for s in self.scorers:
            if s.label == self.scorer.value:
                return s
        return self.scorers[0]

    def _run_safely(self, fn: Callable[[], Any]) -> None:
        if not self._lock.acquire(blocking=False):
            return  # one query at a time; a click while busy is dropped
        try:
            self.busy = True
            t0 = time.perf_counter()
            fn()
            self.last_timing = {"received": t0, "shown": time.perf_counter()}
        except Exception as e:  # show the problem in the panel rather than in a server log
            self.result.content = f"**failed:** {type(e).__name__}: {e}"
        finally:
            self.busy = False
            self._lock.release()

    def imagine(self) -> ScoreResult | None:
        """Score the query view with the selected scorer and show the result (images, the best
        grasp in the scene). Returns the result (None when nothing is loaded)."""
        ctx = self.context()
        if ctx is None or not self.scorers:
            self.result.content = "nothing to imagine on: no step loaded" if ctx is None else "no scorer available"
            return None
        if self.query_T is None:
            self.reset_query()
        assert self.query_T is not None
        scorer = self._scorer()
        self.result.content = f"imagining with {scorer.label} ..."
        res = scorer.score(ctx.key, ctx.record, ctx.bbox, self.query_T[None])
        self._show_query(res, scorer, ctx)
        self.last_query = res
        return res

    def _show_query(self, res: ScoreResult, scorer: ViewScorer, ctx: StepContext) -> None:
        v: ViewResult = res.views[0]
        lines = [f"**score {v.score:.4g}** ({scorer.unit}) · {scorer.label} · step {ctx.record.step}",
                 f"{1e3 * res.seconds:.0f} ms" + (" (TSDF encoded)" if res.encoded else ""),
                 f"map: {v.map_kind}"]
        if v.best_grasp is not None:
            g = v.best_grasp
            lines.insert(1, f"best grasp: quality **{g.quality:.3f}**, width {100 * g.width:.1f} cm")
        self.result.content = "  \n".join(lines)  # text first: it is what the eye looks for
        near, far = cm.depth_range(v.imagined_depth, ctx.record.observation.depth)
        self.depth_img.image = (cm.depth_rgb(v.imagined_depth, near, far, IMAGE_HEIGHT) if v.imagined_depth is not None
                                else cm.upscale(cm.placeholder(), IMAGE_HEIGHT))
        self.quality_img.image = (cm.quality_rgb(v.quality_map, IMAGE_HEIGHT) if v.quality_map is not None
                                  else cm.upscale(cm.placeholder(), IMAGE_HEIGHT))
        if v.best_grasp is not None:
            g = v.best_grasp
            verts, faces = gripper_mesh(g.pose, g.width)
            self.scene.add_mesh_simple("/query/best_grasp", verts, faces, color=tuple(int(c) for c in cm.quality_colors(np.array([g.quality]))[0]),
                                       cast_shadow=False, receive_shadow=False)
        else:
            self._remove("/query/best_grasp")

    def _remove(self, name: str) -> None:
        h = self.scene.get_handle_by_name(name)
        if h is not None:
            h.remove()

    def score_candidates(self) -> list[RescoreRow] | None:
        """Re-score every candidate view of the step (the selected scorer, plus information gain
        when ticked) and show the table; returns its rows."""
        ctx = self.context()
        if ctx is None or not self.scorers:
            return None
        rec = ctx.record
        if not rec.candidates:
            self.table.content = "this step has no candidate views (the loop stopped here): nothing to re-score"
            self.last_rescore = []
            return []
        poses = np.stack([c.T_world_cam for c in rec.candidates])
        main = self._scorer()
        use = [main] + [s for s in self.scorers if s is not main and s.name == "breyer-ig" and self.with_ig.value]
        self.table.content = "scoring ..."
        results = {s.name: s.score(ctx.key, rec, ctx.bbox, poses) for s in use}
        rows = [RescoreRow(k, bool(c.reachable), float(c.score), {n: float(r.views[k].score) for n, r in results.items()})
                for k, c in enumerate(rec.candidates)]
        self.last_rescore = rows
        self.table.content = rescore_markdown(rows, rec.chosen, {n: r.seconds for n, r in results.items()})
        return rows


def best_reachable(rows: list[RescoreRow], name: str) -> int | None:
    """Index of the reachable row with the highest score under ``name``."""
    ok = [r for r in rows if r.reachable and name in r.scores and np.isfinite(r.scores[name])]
    return max(ok, key=lambda r: r.scores[name]).index if ok else None


def rescore_markdown(rows: list[RescoreRow], chosen: int | None, seconds: dict[str, float]) -> str:
    """The comparison table: recorded score, each scorer's score, and whose pick each view is."""
    names = list(seconds)
    picks = {n: best_reachable(rows, n) for n in names}
    head = "| view | recorded | " + " | ".join(names) + " | |\n|---|---|" + "---|" * len(names) + "---|\n"
    body = []
    for r in rows:
        marks = []
        if r.index == chosen:
            marks.append("recorded choice")
        marks += [f"{n} pick" for n in names if picks[n] == r.index]
        cells = " | ".join(f"{r.scores[n]:.3g}" for n in names)
        body.append(f"| {r.index}{'' if r.reachable else ' (unreachable)'} | {r.recorded:.3g} | {cells} | "
                    f"{', '.join(marks)} |")
    foot = " · ".join(f"{n}: {1e3 * s:.0f} ms" for n, s in seconds.items())
    agree = [n for n in names if picks[n] == chosen]
    verdict = (f"the recorded choice (view {chosen}) is also the pick of: {', '.join(agree)}" if agree
               else f"no scorer here picks the recorded choice (view {chosen})" if chosen is not None
               else "the loop chose no view at this step")
    return head + "\n".join(body) + f"\n\n{verdict}  \n{foot}"
