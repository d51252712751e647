"""The "Imagine" tab: set a query view (drag the blue query camera, or take the browser's camera) and ask
a scorer what the policy would imagine from there, or re-score every candidate view of the step
(:mod:`acevis.viewer.rescore`).

The query camera is the depth camera of the step (its intrinsics); only its pose comes from the
gizmo or the browser. Viser's cameras follow OpenCV axes (+z forward, +y down) like acevis, so
the browser camera's ``(wxyz, position)`` is ``T_world_cam`` as it is. A query taken from the
browser camera sits at the eye: its gizmo and frustum are hidden while it is the query (drawn
there they would cover the page), and the next step starts again from its chosen view.

Results name the episode and step they were computed on; when the step or episode on screen
changes they are cleared (:meth:`ImaginePanel.step_changed`), never left looking current. The
query camera has its own colour and size (:data:`~acevis.viewer.colormaps.QUERY_RGB`, larger than
the candidates' frustums) with a legend entry in the tab; a model score of a view outside the views
the model was trained on says so (:func:`acevis.viewer.view_range.range_hint`).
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
from acevis.core.records import EpisodeStart, StepRecord
from acevis.viewer import colormaps as cm
from acevis.viewer import legends
from acevis.viewer.panels import IMAGE_HEIGHT
from acevis.viewer.rescore import Rescore, rescore_html, rescore_step, rescore_summary
from acevis.viewer.scoring import ScoreResult, ViewResult, ViewScorer
from acevis.viewer.shapes import frustum_params, gripper_mesh, pose_to_viser, viser_to_pose
from acevis.viewer.view_range import range_hint

QUERY_FRUSTUM_SCALE = 0.06
"""Size of the query camera's frustum (viser scale; the candidates' are 0.027-0.038)."""
QUERY_FRUSTUM_THICKNESS = 0.005
GRASP_DELAY_S = 0.15
"""How long after the result text the best grasp joins the 3D scene (see :meth:`ImaginePanel._show_query`)."""


@dataclass
class ShownStep:
    """What the panel needs from the app about the step on screen (not the loop's
    :class:`acevis.core.loop.StepContext`, what a policy sees when it plans)."""

    key: Any
    """Cache key of the step (episode key, step index)."""
    record: StepRecord
    bbox: Bbox
    label: str = ""
    """The episode's label (named in every result)."""
    start: EpisodeStart | None = None
    episode: Any = None
    """The :class:`~acevis.viewer.episodes.ViewerEpisode` (its steps, for the policy replay)."""

    @property
    def where(self) -> str:
        return f"{self.label} · step {self.record.step}"


class ImaginePanel:
    """The "Imagine" tab (see module docstring).

    ``context()`` returns the step on screen (None when nothing is loaded); ``recolour(scores,
    what)`` recolours the candidate frustums (None: back to the recorded scores). Results are kept
    in :attr:`last_query` and :attr:`last_rescore` (what the tests and the benchmark read).
    """

    def __init__(self, server: Any, gui: Any, scorers: list[ViewScorer], notes: list[str],
                 context: Callable[[], ShownStep | None],
                 recolour: Callable[[NDArray[np.float64] | None, str], None] | None = None) -> None:
        self.server = server
        self.scene = server.scene
        self.scorers = list(scorers)
        self.context = context
        self.recolour = recolour or (lambda _s, _w: None)
        self._lock = threading.Lock()
        self._pending: Callable[[], Any] | None = None
        self._scene_lock = threading.Lock()
        self.last_query: ScoreResult | None = None
        self.last_rescore: Rescore | None = None
        self.query_T: NDArray[np.float64] | None = None
        self.query_from = "chosen"
        """Where the query pose came from: "chosen", "gizmo", "browser" or "set"."""
        self.shown_key: Any = None
        """Step key the results on screen belong to (None: nothing shown)."""
        self._shown_label = ""
        self.busy = False
        self.last_timing: dict[str, float] = {}
        """perf_counter() stamps of the last run: "received" (callback entered), "text" (result
        text handed to viser), "shown" (images and grasp too)."""
        self._replays: dict[Any, Any] = {}
        self.range_hint: str | None = None
        """The last model result's hint that its view is outside the training range (None: inside)."""

        names = [s.label for s in self.scorers] or ["(no scorer available)"]
        gui.add_markdown("Drag the blue query camera, or use your browser's view, then **imagine**: the scorer "
                         "scores that view on this step's TSDF.")
        self.legend = gui.add_image(legends.swatch(cm.QUERY_RGB), label="query camera", format="png")
        gui.add_markdown("the query camera: deep blue, drawn larger than the candidate views (whose colours are "
                         "their scores; magenta = chosen)")
        self.scorer = gui.add_dropdown("scorer", names, initial_value=names[0], hint="what scores the query view")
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
        self.depth_bar = gui.add_image(legends.depth_bar(0.3, 0.8), label="depth colours", format="png")
        self.depth_text = gui.add_markdown("")
        self.quality_img = gui.add_image(blank, label="quality map (query)", format="png")
        self.quality_bar = gui.add_image(legends.quality_map_bar(), label="quality colours", format="png")
        self.quality_text = gui.add_markdown("")
        gui.add_divider()
        self.rescore_btn = gui.add_button("score all candidates", icon="list-numbers", disabled=not self.scorers,
                                          hint="re-run the recording's own policy (its recorded config) on this "
                                               "step's candidate views; frustums are recoloured by the result")
        self.with_ig = gui.add_checkbox("also the other scorers", initial_value=True,
                                        visible=len({s.name for s in self.scorers}) > 1)
        self.summary = gui.add_markdown("")
        self.table = gui.add_html("")

        self.gizmo = self.scene.add_transform_controls("/query/gizmo", scale=0.07, line_width=2.0,
                                                       depth_test=False, visible=True)
        self.frustum: Any = None
        self.gizmo.on_update(self._on_gizmo)
        self.use_camera.on_click(self._on_use_camera)
        self.reset_view.on_click(lambda _e: self.reset_query())
        self.imagine_btn.on_click(lambda _e: self._run_safely(self.imagine))
        self.rescore_btn.on_click(lambda _e: self._run_safely(self.score_candidates))

    # -- the query pose --------------------------------------------------------------------------
    def set_query(self, T_world_cam: NDArray[np.floating], move_gizmo: bool = True, source: str = "set") -> None:
        """Set the query camera pose ``T_world_cam`` (4, 4), OpenCV axes; ``source`` "browser" hides
        the gizmo and its frustum (they would sit at the eye)."""
        T = np.asarray(T_world_cam, dtype=np.float64)
        if move_gizmo:
            q, t = pose_to_viser(T)
            self.gizmo.wxyz, self.gizmo.position = q, t
        ctx = self.context()
        if ctx is not None and self.frustum is None:
            fov, aspect = frustum_params(ctx.record.observation.intrinsics)
            self.frustum = self.scene.add_camera_frustum(
                "/query/gizmo/frustum", fov=fov, aspect=aspect, scale=QUERY_FRUSTUM_SCALE, color=cm.QUERY_RGB,
                thickness=QUERY_FRUSTUM_THICKNESS, variant="wireframe", cast_shadow=False, receive_shadow=False)
        show = source != "browser"
        self.gizmo.visible = show
        if self.frustum is not None:
            self.frustum.visible = show
        # last: whoever watches query_from (another thread, a test) then sees the gizmo in its state
        self.query_T = T
        self.query_from = source

    def reset_query(self) -> None:
        """Query = the step's chosen next view, else its camera, else a view above the bbox."""
        ctx = self.context()
        if ctx is None:
            return
        rec = ctx.record
        if rec.chosen_view is not None:
            self.set_query(rec.chosen_view.T_world_cam, source="chosen")
        elif rec.observation is not None:
            self.set_query(rec.observation.T_world_cam, source="chosen")
        else:
            c = ctx.bbox.center
            self.set_query(look_at(c + np.array([0.0, -0.2, 0.3]), c), source="chosen")

    def _on_gizmo(self, event: Any) -> None:
        self.query_T = viser_to_pose(self.gizmo.wxyz, self.gizmo.position)
        self.query_from = "gizmo"
        if getattr(event, "phase", "end") == "end" and self.auto.value and self.scorers:
            self._run_safely(self.imagine)

    def _on_use_camera(self, event: Any) -> None:
        client = getattr(event, "client", None)
        if client is None:
            return
        cam = client.camera
        self.set_query(viser_to_pose(cam.wxyz, cam.position), source="browser")
        if self.auto.value and self.scorers:
            self._run_safely(self.imagine)

    # -- keeping results tied to the step on screen ------------------------------------------------
    def step_changed(self, new_episode: bool = False) -> None:
        """The app shows another step or episode: clear results computed elsewhere (saying which),
        give back the frustums' recorded colours, and move a browser-camera query (or, on a new
        episode, any query) back to the new step's chosen view."""
        ctx = self.context()
        key = ctx.key if ctx is not None else None
        if self.shown_key is not None and self.shown_key != key:
            was = self._where_shown
            now = ctx.where if ctx is not None else "nothing"
            self.result.content = f"*the result for {was} was cleared: now on {now}; click **imagine***"
            blank = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            self.depth_img.image, self.quality_img.image = blank, blank
            self.depth_text.content = self.quality_text.content = ""
            self.range_hint = None
            if self.last_rescore is not None:
                self.summary.content = f"*the scores for {was} were cleared: click **score all candidates***"
                self.table.content = ""
                self.last_rescore = None
            with self._scene_lock:
                self._remove("/query/best_grasp")
                self.shown_key = None
            self.recolour(None, "")
        if new_episode or self.query_from == "browser" or self.query_T is None:
            self.reset_query()

    @property
    def _where_shown(self) -> str:
        k = self.shown_key
        return f"{self._shown_label} · step {k[1]}" if isinstance(k, tuple) and len(k) == 2 else "another step"

    def prepare(self) -> None:
        """Encode the shown step's TSDF for every scorer that caches it (the app calls this in the
        background after a step change, so the next "imagine" is warm)."""
        ctx = self.context()
        if ctx is None:
            return
        for s in self.scorers:
            prep = getattr(s, "prepare", None)
            if prep is not None:
                prep(ctx.key, ctx.record, start=ctx.start)

    # -- running scorers -------------------------------------------------------------------------
    def _scorer(self) -> ViewScorer:
        for s in self.scorers:
            if s.label == self.scorer.value:
                return s
        return self.scorers[0]

    def _run_safely(self, fn: Callable[[], Any]) -> None:
        """Run ``fn`` (imagine, score all) with its errors shown in the panel, one at a time: a
        request while one runs is kept and run next (the latest one wins), never dropped."""
        with self._lock:
            if self.busy:
                self._pending = fn
                return
            self.busy = True
        while True:
            try:
                self.last_timing = {"received": time.perf_counter()}
                fn()
                self.last_timing["shown"] = time.perf_counter()
            except Exception as e:  # show the problem in the panel rather than in a server log
                self.result.content = f"**failed:** {type(e).__name__}: {e}"
            with self._lock:
                nxt, self._pending = self._pending, None
                if nxt is None:
                    self.busy = False
                    return
            fn = nxt

    def imagine(self) -> ScoreResult | None:
        """Score the query view with the selected scorer and show the result (text, images, the
        best grasp in the scene). Returns the result (None when nothing is loaded)."""
        ctx = self.context()
        if ctx is None or not self.scorers:
            self.result.content = "nothing to imagine on: no step loaded" if ctx is None else "no scorer available"
            return None
        if self.query_T is None:
            self.reset_query()
        assert self.query_T is not None
        scorer = self._scorer()
        res = scorer.score(ctx.key, ctx.record, ctx.bbox, self.query_T[None], start=ctx.start)
        self.last_timing["scored"] = time.perf_counter()
        self._show_query(res, scorer, ctx)
        self.last_query = res
        return res

    def _show_query(self, res: ScoreResult, scorer: ViewScorer, ctx: ShownStep) -> None:
        v: ViewResult = res.views[0]
        where = {"browser": "your browser's view (its camera is hidden while you look through it)",
                 "gizmo": "the blue query camera", "chosen": "the step's chosen view"}.get(self.query_from,
                                                                                             "the set pose")
        lines = [f"**score {v.score:.4g}** ({scorer.unit}) · {scorer.label}",
                 f"on **{ctx.where}** · query: {where}",
                 f"{1e3 * res.seconds:.0f} ms" + (" (TSDF encoded)" if res.encoded else "")]
        if v.best_grasp is not None:
            g = v.best_grasp
            lines.insert(1, f"best grasp: quality **{g.quality:.3f}**, width {100 * g.width:.1f} cm")
        lines += [f"*{n}*" for n in res.notes]
        chosen = ctx.record.chosen_view
        if (self.query_from == "chosen" and chosen is not None and ctx.start is not None
                and ctx.start.policy.startswith("ace-nbv") and scorer.name.startswith("ace-nbv")):
            lines.append(f"recorded score of this view: {chosen.score:.4g} (the run drew its own grasp centres; "
                         "**score all candidates** replays them and gives the recorded scores)")
        self.range_hint = range_hint(v.T_world_cam, ctx.bbox.center) if scorer.name.startswith("ace-nbv") else None
        if self.range_hint is not None:
            lines.append(self.range_hint)
        self.result.content = "  \n".join(lines)  # text first: it is what the eye looks for
        self.last_timing["text"] = time.perf_counter()
        self.shown_key, self._shown_label = ctx.key, ctx.label
        if v.imagined_depth is not None:
            near, far = cm.depth_range(v.imagined_depth)
            self.depth_img.image = cm.depth_rgb(v.imagined_depth, near, far, IMAGE_HEIGHT)
            self.depth_bar.image = legends.depth_bar(near, far)
            self.depth_text.content = legends.range_caption(near, far, "m (depth; dark grey = no surface)")
        else:
            self.depth_img.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            self.depth_text.content = "no imagined depth from this scorer"
        self._show_map(v)
        # the gripper last, a moment later: a change to the 3D scene makes the page render a WebGL
        # frame (on a software-rendered page, hundreds of ms) before it paints the text above
        key = ctx.key
        timer = threading.Timer(GRASP_DELAY_S, self._show_grasp, (v, key))
        timer.daemon = True
        timer.start()

    def _show_grasp(self, v: ViewResult, key: Any) -> None:
        with self._scene_lock:
            if self.shown_key != key:  # the step changed meanwhile: the result was cleared
                return
            if v.best_grasp is not None:
                g = v.best_grasp
                verts, faces = gripper_mesh(g.pose, g.width)
                color = tuple(int(c) for c in cm.quality_colors(np.array([g.quality]))[0])
                self.scene.add_mesh_simple("/query/best_grasp", verts, faces, color=color, cast_shadow=False,
                                           receive_shadow=False)
            else:
                self._remove("/query/best_grasp")

    def _show_map(self, v: ViewResult) -> None:
        if v.quality_map is None:
            self.quality_img.image = cm.upscale(cm.placeholder(), IMAGE_HEIGHT)
            self.quality_text.content = "no quality map from this scorer"
            return
        box = legends.target_crop(v.quality_map)
        self.quality_img.image = cm.quality_rgb(legends.crop(v.quality_map, box), IMAGE_HEIGHT)
        what = "quality 0 .. 1" if v.map_kind == "quality" else f"{v.map_kind}, 0 .. 1"
        self.quality_text.content = f"{what} · {box.describe()} · dark grey: no grasp centre projects there"

    def _remove(self, name: str) -> None:
        h = self.scene.get_handle_by_name(name)
        if h is not None:
            h.remove()

    def replay_for(self, ctx: ShownStep) -> tuple[Any, str]:
        """The episode's :class:`~acevis.viewer.replay.PolicyReplay` (built once), or (None, why not)."""
        from acevis.viewer.replay import PolicyReplay, ReplayUnavailable

        key = ctx.key[0] if isinstance(ctx.key, tuple) else ctx.key
        if key not in self._replays:
            if ctx.start is None or ctx.episode is None:
                self._replays[key] = "the episode has no recorded start"
            else:
                try:
                    self._replays[key] = PolicyReplay(ctx.start, ctx.episode.steps)
                except ReplayUnavailable as e:
                    self._replays[key] = str(e)
        got = self._replays[key]
        return (None, got) if isinstance(got, str) else (got, "")

    def score_candidates(self) -> Rescore | None:
        """Re-score every candidate view of the step (the recording's policy with its recorded
        config, plus the other scorers when ticked), show the table and recolour the frustums."""
        ctx = self.context()
        if ctx is None or not self.scorers:
            return None
        rec = ctx.record
        self.shown_key, self._shown_label = ctx.key, ctx.label
        if not rec.candidates or ctx.start is None:
            self.summary.content = (f"**{ctx.where}** has no candidate views (the loop stopped here): "
                                    "nothing to re-score")
            self.table.content = ""
            self.last_rescore = Rescore(ctx.label, rec.step, ctx.start.policy if ctx.start else "", [], None, "")
            return self.last_rescore
        self.summary.content = f"scoring the {len(rec.candidates)} candidates of {ctx.where} ..."
        replay, why = (None, "") if ctx.start.policy == "breyer-ig" else self.replay_for(ctx)
        res = rescore_step(ctx.label, ctx.start, rec, ctx.bbox, self.scorers, replay, why, bool(self.with_ig.value),
                           key=ctx.key)
        self.last_rescore = res
        self.summary.content = rescore_summary(res)
        self.table.content = rescore_html(res)
        coloured = res.colour_scores()
        if coloured is not None:
            self.recolour(*coloured)
        return res
