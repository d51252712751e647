"""One browser's view of the app: its episode, step, selected candidate, playback, imagine query and
results, layer toggles, comparison and Evaluation-tab selection.

A :class:`Session` builds its panels with one client's GUI API (``client.gui``) and draws with its
scene API (``client.scene``), so nothing it shows reaches another browser: two researchers on one
server (or one with two tabs) each work on their own episode. The app
(:class:`~acevis.viewer.app.ViewerApp`) makes a session when a browser connects and drops it when
it disconnects; one more, its *home* session, draws into a client with no browser
(:mod:`acevis.viewer.detached`) for scripts and tests.

What sessions share is the app's: the loaded episodes (the recording dropdown lists the same
ones everywhere), the scorers and their caches, and the evaluation folder. With "share step and
recording with other tabs" ticked (default off; on for every tab when the app is made with
``shared=True``) a session's step and recording changes are applied to the other sharing sessions
too: the follow mode, only when asked for.

Every change goes through a session's methods (``set_step``, ``select_candidate``, ...), whether
it comes from a GUI callback, the play thread, a live run or a test, so its scene and its panels
never disagree.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.viewer.episodes import ViewerEpisode
from acevis.viewer.framing import PANEL_SHARE, frame_scene, scene_points
from acevis.viewer.imagine_panel import ImaginePanel, ShownStep
from acevis.viewer.layers import SceneLayers
from acevis.viewer.panels import (
    NONE_OPTION,
    LayersPanel,
    PlaybackPanel,
    SummaryPanel,
    ViewsPanel,
    candidate_options,
    option_index,
)
from acevis.viewer.plots import PlotPanel
from acevis.viewer.status import step_status


@dataclass
class ViewerState:
    """What is on screen: ``episode`` index into the app's episodes, ``step`` index, ``selected``
    candidate (None: follow the chosen one), ``playing``."""

    episode: int = 0
    step: int = 0
    selected: int | None = None
    playing: bool = False


class Session:
    """One browser's panels, scene and state (see module docstring).

    ``app``: the :class:`~acevis.viewer.app.ViewerApp` (its episodes, scorers, evaluation folder);
    ``client``: the viser client handle to draw into (a browser's, or a detached one: ``home``
    True, then framing sets the server's initial camera instead of a browser's); ``start``: the
    state to open with (episode and step; default the first episode's first step).
    """

    def __init__(self, app: Any, client: Any, home: bool = False, start: ViewerState | None = None) -> None:
        import viser

        from acevis.viewer.compare import CompareView

        self.app = app
        self.client = client
        self.home = home
        self.scene = client.scene
        self.state = ViewerState()
        self._lock = threading.RLock()
        self._drawing = False
        self.closed = False
        self.last_draw_seconds = 0.0
        self.shown: tuple[Any, int, int | None] | None = None
        """(episode key, step, selected candidate) of the last completed redraw."""
        self.recoloured: tuple[Any, NDArray[np.float64], str] | None = None
        """(step key, scores, what) the candidate frustums are coloured by instead of the recorded scores."""
        self._play_thread: threading.Thread | None = None
        gui = client.gui
        self.status = gui.add_markdown("")
        self.layers = SceneLayers(client, on_candidate_click=self.select_candidate, max_grasps=app.max_grasps,
                                  cache=app.geometry)
        self.playback = PlaybackPanel(gui, self.labels())
        self.share = gui.add_checkbox("share step and recording with other tabs", initial_value=bool(app.shared),
                                      hint="off: this tab is yours alone; on: its step and recording follow (and "
                                           "lead) every other tab that shares")
        tabs = gui.add_tab_group()
        self.evaluation = None
        if app.eval_folder is not None:
            from acevis.viewer.eval_links import EvalLinks

            with tabs.add_tab("Evaluation", icon=viser.Icon.TABLE):
                self.evaluation = EvalLinks(self, gui, app.eval_folder, app.eval_factories)
        with tabs.add_tab("Views", icon=viser.Icon.CAMERA):
            self.views = ViewsPanel(gui)
        with tabs.add_tab("Imagine", icon=viser.Icon.SPARKLES):
            self.imagine = ImaginePanel(client, gui, app.scorers, list(app.notes), self._step_context,
                                        self.recolour_candidates)
        with tabs.add_tab("Plot", icon=viser.Icon.CHART_LINE):
            self.plot = PlotPanel(gui)
        with tabs.add_tab("Episode", icon=viser.Icon.INFO_CIRCLE):
            self.summary = SummaryPanel(gui)
        with tabs.add_tab("Compare", icon=viser.Icon.COLUMNS):
            self.compare = CompareView(client, gui, on_link=lambda i: self.set_step(i), max_grasps=app.max_grasps)
        with tabs.add_tab("Layers", icon=viser.Icon.STACK_2):
            self.layer_panel = LayersPanel(gui, self.layers, app.max_grasps)
        self.tabs = tabs
        self._wire()
        if not home:
            client.camera.on_update(lambda _cam: self.compare.camera_moved())
        if app.episodes:
            self.playback.follow.visible = any(e.live for e in app.episodes)
            st = start or ViewerState()
            self.set_episode(st.episode, step=st.step, propagate=False)
            if self.evaluation is not None:
                self.evaluation.dashboard.hide()  # an episode is open: the 3D view gets the page
        else:
            self.status.content = ("pick an episode in the dashboard or the Evaluation tab" if app.eval_folder is not None
                                   else "no episode loaded yet: waiting for a run") + app.problems_markdown()
            self.playback.show_controls(False)  # no step controls for no episode

    # -- what is on screen -----------------------------------------------------------------------
    @property
    def episodes(self) -> list[ViewerEpisode]:
        return list(self.app.episodes)

    def labels(self) -> list[str]:
        return [e.label for e in self.app.episodes]

    @property
    def episode(self) -> ViewerEpisode | None:
        eps = self.app.episodes
        return eps[self.state.episode] if eps and self.state.episode < len(eps) else None

    @property
    def record(self) -> Any:
        ep = self.episode
        return ep.step(self.state.step) if ep is not None and ep.steps else None

    @property
    def client_id(self) -> int:
        return int(self.client.client_id)

    # -- wiring ---------------------------------------------------------------------------------
    def _wire(self) -> None:
        pb = self.playback

        @pb.step.on_update
        def _(_e: Any) -> None:
            ep = self.episode
            i = int(pb.step.value)
            if ep is not None and i != self.state.step and i < ep.n_steps:
                self.set_step(i, from_slider=True)

        @pb.play.on_click
        def _(_e: Any) -> None:
            self.set_playing(not self.state.playing)

        @pb.recording.on_update
        def _(_e: Any) -> None:
            labels = self.labels()
            if pb.recording.value in labels and labels.index(pb.recording.value) != self.state.episode:
                self.set_episode(labels.index(pb.recording.value))

        @self.views.candidate.on_update
        def _(_e: Any) -> None:
            if self._drawing:
                return  # our own update while redrawing
            k = option_index(self.views.candidate.value)
            if k != self.state.selected:
                self.select_candidate(k)

        @self.layer_panel.n_grasps.on_update
        def _(_e: Any) -> None:
            self.layers.max_grasps = int(self.layer_panel.n_grasps.value)
            self.refresh()

    def _step_context(self) -> ShownStep | None:
        ep, rec = self.episode, self.record
        if ep is None or rec is None or ep.start is None:
            return None
        return ShownStep((ep.key, rec.step), rec, ep.start.setup.target_bbox, ep.label, ep.start, ep)

    # -- state changes --------------------------------------------------------------------------
    def set_episode(self, index: int, step: int = 0, propagate: bool = True) -> None:
        """Show episode ``index`` from step ``step`` (default its first), framed."""
        with self._lock:
            if self.closed or not self.app.episodes:
                return
            self.state = ViewerState(episode=max(0, min(int(index), len(self.app.episodes) - 1)),
                                     playing=self.state.playing)
            ep = self.episode
            assert ep is not None
            self.sync_labels()
            self.playback.show_controls(True)
            self.playback.recording.value = ep.label
            self.layers.show_episode(ep)
            self.summary.show(ep)
            self.playback.set_range(ep.n_steps)
            self.frame(ep)
            self.imagine.frustum = None
            self.set_step(step, new_episode=True, propagate=False)
        if propagate:
            self.app.propagate(self, "episode", self.state.episode, self.state.step)

    def frame(self, ep: ViewerEpisode | None) -> None:
        """Point this browser's camera (the home session: the initial camera of new browsers) at
        ``ep``'s scene, far enough to see the TSDF cube and every camera (and the compared episode
        beside it)."""
        if ep is None or ep.start is None:
            return
        pts = scene_points(ep)
        centre = ep.start.setup.target_bbox.center
        if self.compare.active:
            pts = np.concatenate([pts, scene_points(self.compare.episode) + self.compare.scene_offset()])
            centre = pts.mean(0)
        if self.home:
            cam0 = self.app.server.initial_camera
            f = frame_scene(centre, pts, fov_y=float(cam0.fov), panel=PANEL_SHARE)
            cam0.position, cam0.look_at = f.position, f.look_at
            return
        cam = self.client.camera
        try:
            fov, aspect = float(cam.fov), float(cam.aspect or 1.4)
        except AssertionError:  # no camera message from the browser yet
            return
        f = frame_scene(centre, pts, fov_y=fov, aspect=aspect, panel=PANEL_SHARE)
        cam.position, cam.look_at, cam.up_direction = f.position, f.look_at, f.up

    def set_step(self, i: int, from_slider: bool = False, new_episode: bool = False, propagate: bool = True) -> None:
        """Show step ``i`` (clamped) of the current episode."""
        with self._lock:
            ep = self.episode
            if self.closed or ep is None or not ep.steps:
                return
            i = max(0, min(int(i), ep.n_steps - 1))
            changed = i != self.state.step or new_episode
            self.state.step = i
            if changed:
                self.state.selected = None
            if not from_slider and int(self.playback.step.value) != i:
                self.playback.step.value = i
            self._draw()
            if changed:
                self.imagine.step_changed(new_episode)
                self.compare.follow(i)
                self.app.step_shown(self)
        if propagate and changed and not new_episode:
            self.app.propagate(self, "step", self.state.episode, i)

    def select_candidate(self, k: int | None) -> None:
        """Outline candidate ``k`` (None: back to the chosen view) and show its images."""
        with self._lock:
            rec = self.record
            if rec is None:
                return
            if k is not None and not 0 <= k < len(rec.candidates):
                k = None
            self.state.selected = k
            self._draw()

    def set_playing(self, playing: bool) -> None:
        """Start or stop stepping through the episode at the chosen rate (a thread of this session)."""
        with self._lock:
            ep = self.episode
            if playing and ep is not None and self.state.step >= ep.n_steps - 1 and not ep.live:
                self.set_step(0)  # play again from the start
            self.state.playing = bool(playing) and not self.closed
            self.playback.set_playing(self.state.playing)
            if self.state.playing and (self._play_thread is None or not self._play_thread.is_alive()):
                self._play_thread = threading.Thread(target=self._play, name="acevis-viewer-play", daemon=True)
                self._play_thread.start()

    def _play(self) -> None:
        stop = self.app.stopping
        while self.state.playing and not self.closed and not stop.is_set():
            stop.wait(1.0 / max(float(self.playback.fps.value), 0.1))
            ep = self.episode
            if not self.state.playing or ep is None or self.closed:
                return
            if self.state.step >= ep.n_steps - 1:
                if not ep.live:
                    self.set_playing(False)
                    return
                continue
            self.set_step(self.state.step + 1)

    def refresh(self) -> None:
        """Redraw the current step (after a layer option changed or a live episode grew)."""
        with self._lock:
            self._draw()

    def recolour_candidates(self, scores: NDArray[np.float64] | None, what: str) -> None:
        """Colour the shown step's candidate frustums by ``scores`` (K,) (e.g. re-scored), saying
        ``what`` they are; None gives back the recorded scores' colours."""
        with self._lock:
            ctx = self._step_context()
            self.recoloured = None if scores is None or ctx is None else (ctx.key, np.asarray(scores, np.float64), what)
            self._draw()

    def _apply_recolour(self, rec: Any) -> tuple[NDArray[np.float64], str] | None:
        ctx = self._step_context()
        if self.recoloured is None or ctx is None or self.recoloured[0] != ctx.key:
            return None
        _, scores, what = self.recoloured
        return (scores, what) if self.layers.recolour_candidates(rec, scores, what) else None

    def _draw(self) -> None:
        ep, rec = self.episode, self.record
        if ep is None or rec is None or self.closed:
            return
        t0 = time.perf_counter()
        sel = self.state.selected
        self.layers.show_step(ep, self.state.step, sel)
        recoloured = self._apply_recolour(rec)
        opts = candidate_options(rec)
        want = opts[sel + 1] if sel is not None and sel + 1 < len(opts) else NONE_OPTION
        self._drawing = True
        try:
            if tuple(self.views.candidate.options) != tuple(opts):
                self.views.candidate.options = opts
            if self.views.candidate.value != want:
                self.views.candidate.value = want
        finally:
            self._drawing = False
        self.views.show(rec, sel, ep.start.policy if ep.start is not None else None, recoloured)
        self.plot.show(ep, self.state.step)
        self.playback.step_text.content = step_status(rec, self.state.step, ep.n_steps, ep.start, ep.end, ep.live)
        self.status.content = self.status_text(ep)
        self.last_draw_seconds = time.perf_counter() - t0
        self.shown = (ep.key, rec.step, sel)

    def status_text(self, ep: ViewerEpisode) -> str:
        """The line at the top of the panel: the episode's label, what is wrong with it, and the
        files that could not be opened with it."""
        warn = f"  \n**{ep.problem}**" if ep.problem else ""
        return f"**{ep.label}**{warn}{self.app.problems_markdown()}"

    # -- the app's episodes changed ---------------------------------------------------------------
    def sync_labels(self) -> None:
        """The recording dropdown lists the app's episodes (shown when there are several)."""
        labels = self.labels()
        if labels and tuple(self.playback.recording.options) != tuple(labels):
            self.playback.recording.options = labels
        self.playback.recording.visible = len(labels) > 1
        if any(e.live for e in self.app.episodes):
            self.playback.follow.visible = True

    def episode_changed(self, ep: ViewerEpisode) -> None:
        """A live episode got a start, a step or its end: update the panels (and jump to the
        newest step when "follow" is on and it is on screen)."""
        with self._lock:
            if self.closed or self.episode is not ep:
                return
            self.sync_labels()
            if self.playback.recording.value != ep.label:
                self.playback.recording.value = ep.label
            self.playback.set_range(ep.n_steps)
            self.summary.show(ep)
            if ep.key != self.layers.episode_key:
                self.layers.show_episode(ep)
                self.frame(ep)
            if ep.steps and (self.playback.follow.value or self.state.step >= ep.n_steps):
                self.set_step(ep.n_steps - 1, propagate=False)
            else:
                self._draw()
            if int(self.playback.step.value) != self.state.step:  # the slider and the text agree
                self.playback.step.value = self.state.step

    def add_episode(self, ep: ViewerEpisode, show: bool = True) -> int:
        """Add ``ep`` to the app's episodes (every tab's dropdown) and show it here when ``show``."""
        return int(self.app.add_episode(ep, show=show, session=self))

    def close(self) -> None:
        """The browser has gone: stop playing and drawing (its handles are dead)."""
        with self._lock:
            self.closed = True
            self.state.playing = False
