"""The viewer application: one viser server, the scene layers, the panels and the state that ties
them together (which episode, which step, which candidate, playing or not).

Every change goes through :class:`ViewerApp` methods (``set_step``, ``select_candidate``, ...),
whether it comes from a GUI callback, the play thread, a live run or a test, so the scene and the
panels never disagree. All GUI state is shared by every connected browser. An evaluation folder
(:mod:`acevis.viewer.evaluation`) adds an Evaluation tab whose rows open episodes here.
"""

from __future__ import annotations

import contextlib
import io
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.viewer.background import Background
from acevis.viewer.episodes import ViewerEpisode
from acevis.viewer.framing import apply_framing, scene_points
from acevis.viewer.imagine_panel import ImaginePanel, StepContext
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
from acevis.viewer.scoring import ViewScorer
from acevis.viewer.status import step_status, unique_label


@contextlib.contextmanager
def _quiet(on: bool) -> Iterator[None]:
    """Swallow what is printed to stdout meanwhile (viser's banner and goodbye), when ``on``."""
    if not on:
        yield
        return
    with contextlib.redirect_stdout(io.StringIO()):
        yield


@dataclass
class ViewerState:
    """What is on screen: ``episode`` index into the app's episodes, ``step`` index, ``selected``
    candidate (None: follow the chosen one), ``playing``."""

    episode: int = 0
    step: int = 0
    selected: int | None = None
    playing: bool = False


class ViewerApp:
    """The acevis web app (see module docstring).

    episodes: what to show (more can be added with :meth:`add_episode`); host/port: where to serve
    (port 0 picks a free one; a taken port moves to the next free one: read :attr:`url`);
    scorers: the interactive scorers (default: :func:`acevis.viewer.scoring.default_scorers`);
    notes: lines shown under the scorer picker (why a scorer is missing); warm_up: run each
    scorer once on the first step in the background, and encode each newly shown step's TSDF in
    the background, so an "imagine" click pays only the decoders. token: serve only to requests
    that carry it (:attr:`url` then includes it); None serves everyone who passes the origin
    checks (every request is checked by :class:`acevis.viewer.access.AccessGate`: only the app's
    own origin, and on a loopback bind only this machine's host names). evaluation: an
    :class:`~acevis.viewer.evaluation.EvalFolder` to browse; eval_factories: ``{"source_factory":
    ..., "policy_factory": ..., "trusted_source": ...}`` for its re-runs (default: from its
    config.json; a ``MODULE:FACTORY`` source it names is imported only when it equals
    ``trusted_source``, the one the user passed with ``acevis view --source``).
    """

    def __init__(self, episodes: list[ViewerEpisode] | None = None, host: str = "127.0.0.1", port: int = 8080,
                 scorers: list[ViewScorer] | None = None, notes: list[str] | None = None,
                 verbose: bool = False, max_grasps: int = 25, title: str = "acevis", warm_up: bool = True,
                 token: str | None = None, evaluation: Any = None, eval_factories: dict[str, Any] | None = None) -> None:
        import viser

        from acevis.viewer.access import AccessGate, gated_viser_server, is_loopback
        from acevis.viewer.compare import CompareView

        self.episodes: list[ViewerEpisode] = []
        for ep in episodes or []:
            ep.label = unique_label(ep.label, [e.label for e in self.episodes])
            self.episodes.append(ep)
        self.state = ViewerState()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._drawing = False
        self._closed = False
        self.last_draw_seconds = 0.0
        self.shown: tuple[Any, int, int | None] | None = None
        """(episode key, step, selected candidate) of the last completed redraw."""
        self.recoloured: tuple[Any, NDArray[np.float64], str] | None = None
        """(step key, scores, what) the candidate frustums are coloured by instead of the recorded scores."""
        if scorers is None:
            from acevis.viewer.scoring import default_scorers

            scorers, found_notes = default_scorers()
            notes = list(notes or []) + found_notes
        with _quiet(not verbose):  # viser prints a banner to stdout unconditionally
            self.gate = AccessGate(token or None, loopback_only=is_loopback(host))
            self.server = gated_viser_server(self.gate, host=host, port=port, label=title, verbose=verbose)
        self._verbose = verbose
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        gui = self.server.gui
        self.status = gui.add_markdown("")
        self.layers = SceneLayers(self.server, on_candidate_click=self.select_candidate, max_grasps=max_grasps)
        self.playback = PlaybackPanel(gui, [e.label for e in self.episodes])
        tabs = gui.add_tab_group()
        self.evaluation = None
        if evaluation is not None:
            from acevis.viewer.eval_links import EvalLinks

            with tabs.add_tab("Evaluation", icon=viser.Icon.TABLE):
                self.evaluation = EvalLinks(self, gui, evaluation, eval_factories or {})
        with tabs.add_tab("Views", icon=viser.Icon.CAMERA):
            self.views = ViewsPanel(gui)
        with tabs.add_tab("Imagine", icon=viser.Icon.SPARKLES):
            self.imagine = ImaginePanel(self.server, gui, scorers, list(notes or []), self._step_context,
                                        self.recolour_candidates)
        with tabs.add_tab("Plot", icon=viser.Icon.CHART_LINE):
            self.plot = PlotPanel(gui)
        with tabs.add_tab("Episode", icon=viser.Icon.INFO_CIRCLE):
            self.summary = SummaryPanel(gui)
        with tabs.add_tab("Compare", icon=viser.Icon.COLUMNS):
            self.compare = CompareView(self.server, gui, on_link=lambda i: self.set_step(i), max_grasps=max_grasps)
        with tabs.add_tab("Layers", icon=viser.Icon.STACK_2):
            self.layer_panel = LayersPanel(gui, self.layers, max_grasps)
        self.tabs = tabs
        self._wire()
        self.background: Background | None = None
        if self.episodes:
            self.set_episode(0)
        else:
            self.status.content = ("pick an episode in the Evaluation tab" if evaluation is not None
                                   else "no episode loaded yet: waiting for a run")
        self.background = Background(self, warm_up)  # after the first step is shown: it warms up on it

    # -- properties -----------------------------------------------------------------------------
    @property
    def url(self) -> str:
        host = self.server.get_host()
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.server.get_port()}{self._query}"

    @property
    def _query(self) -> str:
        """``/?token=...`` when the app is served behind a token, else ``""``."""
        from acevis.viewer.access import TOKEN_PARAM

        return f"/?{TOKEN_PARAM}={self.gate.token}" if self.gate.token is not None else ""

    @property
    def network_urls(self) -> list[str]:
        """Where other machines reach the app (see :func:`acevis.viewer.net.network_urls`)."""
        from acevis.viewer.net import network_urls

        return network_urls(self.server.get_host(), self.server.get_port(), self._query)

    @property
    def episode(self) -> ViewerEpisode | None:
        return self.episodes[self.state.episode] if self.episodes else None

    @property
    def record(self) -> Any:
        ep = self.episode
        return ep.step(self.state.step) if ep is not None and ep.steps else None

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
            labels = [e.label for e in self.episodes]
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

    def _step_context(self) -> StepContext | None:
        ep, rec = self.episode, self.record
        if ep is None or rec is None or ep.start is None:
            return None
        return StepContext((ep.key, rec.step), rec, ep.start.setup.target_bbox, ep.label, ep.start, ep)

    # -- state changes --------------------------------------------------------------------------
    def set_episode(self, index: int) -> None:
        """Show episode ``index`` from its first step, framed."""
        with self._lock:
            self.state = ViewerState(episode=max(0, min(int(index), len(self.episodes) - 1)), playing=self.state.playing)
            ep = self.episode
            assert ep is not None
            self.playback.recording.value = ep.label
            self.layers.show_episode(ep)
            self.summary.show(ep)
            self.playback.set_range(ep.n_steps)
            self.frame(ep)
            self.imagine.frustum = None
            self.set_step(0, new_episode=True)

    def frame(self, ep: ViewerEpisode) -> None:
        """Point the browsers' cameras (and the initial camera of new ones) at ``ep``'s scene, far
        enough to see the TSDF cube and every camera (and the compared episode beside it)."""
        if ep.start is None:
            return
        pts = scene_points(ep)
        if self.compare.active:
            pts = np.concatenate([pts, scene_points(self.compare.episode) + self.compare.scene_offset()])
        apply_framing(self.server, ep.start.setup.target_bbox.center if not self.compare.active else pts.mean(0), pts)

    def set_step(self, i: int, from_slider: bool = False, new_episode: bool = False) -> None:
        """Show step ``i`` (clamped) of the current episode."""
        with self._lock:
            ep = self.episode
            if ep is None or not ep.steps:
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
                if self.background is not None:
                    self.background.step_shown()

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
        with self._lock:
            ep = self.episode
            if playing and ep is not None and self.state.step >= ep.n_steps - 1 and not ep.live:
                self.set_step(0)  # play again from the start
            self.state.playing = bool(playing)
            self.playback.set_playing(self.state.playing)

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
        if ep is None or rec is None:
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
        warn = f"  \n**{ep.problem}**" if ep.problem else ""
        self.status.content = f"**{ep.label}**{warn}"
        self.last_draw_seconds = time.perf_counter() - t0
        self.shown = (ep.key, rec.step, sel)

    # -- more episodes --------------------------------------------------------------------------
    def add_episode(self, ep: ViewerEpisode, show: bool = True) -> int:
        """Add an episode (a live run, a recording opened from the Evaluation tab); returns its index."""
        with self._lock:
            ep.label = unique_label(ep.label, [e.label for e in self.episodes])
            self.episodes.append(ep)
            if ep.live:
                self.playback.follow.visible = True
            labels = [e.label for e in self.episodes]
            self.playback.recording.options = labels
            self.playback.recording.visible = len(labels) > 1
            idx = len(self.episodes) - 1
            if show:
                self.set_episode(idx)
            return idx

    def episode_changed(self, ep: ViewerEpisode) -> None:
        """A live episode got a start, a step or its end: update the panels (and jump to the
        newest step when "follow" is on and it is on screen)."""
        with self._lock:
            if self.episode is not ep:
                return
            labels = [e.label for e in self.episodes]
            if self.playback.recording.options != tuple(labels):
                self.playback.recording.options = labels
                self.playback.recording.value = ep.label
            self.playback.set_range(ep.n_steps)
            self.summary.show(ep)
            if ep.key != self.layers.episode_key:
                self.layers.show_episode(ep)
                self.frame(ep)
            if ep.steps and (self.playback.follow.value or self.state.step >= ep.n_steps):
                self.set_step(ep.n_steps - 1)
            else:
                self._draw()
            if int(self.playback.step.value) != self.state.step:  # the slider and the text agree
                self.playback.step.value = self.state.step

    # -- lifetime -------------------------------------------------------------------------------
    def wait_for_client(self, timeout: float = 30.0) -> bool:
        """Block until a browser is connected (True) or ``timeout`` seconds pass (False)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.server.get_clients():
                return True
            time.sleep(0.05)
        return False

    def serve_forever(self) -> None:
        """Block until interrupted (Ctrl-C), then close."""
        try:
            while not self._stop.is_set():
                self._stop.wait(0.5)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the play thread and the server (idempotent)."""
        if self._closed:
            return
        self._stop.set()
        self._closed = True
        if self.background is not None:
            self.background.close()
        with _quiet(not self._verbose):  # "(viser) Server stopped"
            self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
