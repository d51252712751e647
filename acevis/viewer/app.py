"""The viewer application: one viser server, the episodes it has loaded, and one
:class:`~acevis.viewer.session.Session` per connected browser.

Each browser connection gets its own session (its episode, step, imagine query and results, layer
toggles, comparison), built with that client's GUI and scene handles when it connects
(``server.on_client_connect``) and dropped when it goes; a shared "follow" mode links the tabs
that tick "share step and recording with other tabs" (ticked for every tab with ``shared=True``).
One more session, :attr:`ViewerApp.home`, draws into a client without a browser
(:mod:`acevis.viewer.detached`): new tabs open at its episode and step, and scripts and tests
drive it when no browser is connected. The app's own ``set_step``, ``imagine``, ``layers``, ...
are those of :attr:`ViewerApp.session`: the newest browser's session, else the home one.

An evaluation folder (:mod:`acevis.viewer.evaluation`) adds an Evaluation tab to every session
whose rows open episodes there.
"""

from __future__ import annotations

import contextlib
import io
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
from numpy.typing import NDArray

from acevis.viewer.background import Background
from acevis.viewer.episodes import ViewerEpisode
from acevis.viewer.session import Session, ViewerState
from acevis.viewer.status import unique_label

__all__ = ["ViewerApp", "ViewerState"]


@contextlib.contextmanager
def _quiet(on: bool) -> Iterator[None]:
    """Swallow what is printed to stdout meanwhile (viser's banner and goodbye), when ``on``."""
    if not on:
        yield
        return
    with contextlib.redirect_stdout(io.StringIO()):
        yield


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
    ``trusted_source``, the one the user passed with ``acevis view --source``). shared: every tab
    starts with "share step and recording with other tabs" ticked (the follow mode). problems:
    files that could not be opened with the others, as ``(path, reason)``: every page names them.
    """

    def __init__(self, episodes: list[ViewerEpisode] | None = None, host: str = "127.0.0.1", port: int = 8080,
                 scorers: list[Any] | None = None, notes: list[str] | None = None,
                 verbose: bool = False, max_grasps: int = 25, title: str = "acevis", warm_up: bool = True,
                 token: str | None = None, evaluation: Any = None, eval_factories: dict[str, Any] | None = None,
                 shared: bool = False, problems: list[tuple[str, str]] | None = None) -> None:
        from acevis.viewer.access import AccessGate, gated_viser_server, is_loopback
        from acevis.viewer.detached import detached_client
        from acevis.viewer.page_keys import inject

        self.episodes: list[ViewerEpisode] = []
        for ep in episodes or []:
            ep.label = unique_label(ep.label, [e.label for e in self.episodes])
            self.episodes.append(ep)
        self.max_grasps = max_grasps
        self.shared = bool(shared)
        self.problems: list[tuple[str, str]] = list(problems or [])
        self.eval_folder = evaluation
        self.eval_factories = dict(eval_factories or {})
        from acevis.viewer.layers import GeometryCache

        self.geometry = GeometryCache(128)
        """Step geometry (meshes, voxels, clouds) shared by every session's layers."""
        self.opened_recordings: dict[Any, ViewerEpisode] = {}
        """Recordings the Evaluation tabs have opened, by path (loaded once for every session)."""
        self._lock = threading.RLock()
        self.stopping = threading.Event()
        self._closed = False
        if scorers is None:
            from acevis.viewer.scoring import default_scorers

            scorers, found_notes = default_scorers()
            notes = list(notes or []) + found_notes
        self.scorers: list[Any] = list(scorers)
        self.notes: list[str] = list(notes or [])
        with _quiet(not verbose):  # viser prints a banner to stdout unconditionally
            self.gate = AccessGate(token or None, loopback_only=is_loopback(host), rewrite=inject)
            self.server = gated_viser_server(self.gate, host=host, port=port, label=title, verbose=verbose)
        self._verbose = verbose
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_logo=False)
        self.background: Background | None = None
        self.sessions: dict[int, Session] = {}
        """Client id -> the session of each connected browser."""
        self._follow: queue.Queue[tuple[Session, str, int, int] | threading.Event | None] = queue.Queue()
        self._follower = threading.Thread(target=self._apply_follow, name="acevis-viewer-follow", daemon=True)
        self._follower.start()
        self.home = Session(self, detached_client(self.server), home=True)
        self.background = Background(self, warm_up)  # after the first step is shown: it warms up on it
        self.server.on_client_connect(self._connect)
        self.server.on_client_disconnect(self._disconnect)

    # -- sessions -------------------------------------------------------------------------------
    def _connect(self, client: Any) -> None:
        if self._closed:
            return
        h = self.home.state
        s = Session(self, client, start=ViewerState(episode=h.episode, step=h.step))
        with self._lock:
            self.sessions[int(client.client_id)] = s

    def _disconnect(self, client: Any) -> None:
        with self._lock:
            s = self.sessions.pop(int(client.client_id), None)
        if s is not None:
            s.close()

    def all_sessions(self) -> list[Session]:
        """The home session, then every browser's (in connection order)."""
        with self._lock:
            return [self.home, *self.sessions.values()]

    @property
    def session(self) -> Session:
        """The session the app's own methods act on: the newest browser's, else :attr:`home`."""
        with self._lock:
            return list(self.sessions.values())[-1] if self.sessions else self.home

    def session_of(self, client: Any) -> Session | None:
        """The session of a viser client (or client id); None when it has none (yet)."""
        cid = int(getattr(client, "client_id", client))
        with self._lock:
            return self.sessions.get(cid)

    def propagate(self, source: Session, kind: str, episode: int, step: int) -> None:
        """``source`` moved to ``episode``/``step`` (``kind`` "episode" or "step"): when it shares,
        the other sharing sessions follow (on the follow thread, in order)."""
        if source.closed or not bool(source.share.value):
            return
        self._follow.put((source, kind, episode, step))

    def _apply_follow(self) -> None:
        while True:
            item = self._follow.get()
            if item is None:
                return
            if isinstance(item, threading.Event):
                item.set()
                continue
            source, kind, episode, step = item
            for s in self.all_sessions():
                if s is source or s.closed or not bool(s.share.value):
                    continue
                try:
                    if kind == "episode" or s.state.episode != episode:
                        s.set_episode(episode, step=step, propagate=False)
                    else:
                        s.set_step(step, propagate=False)
                except Exception:  # a tab closing meanwhile: the others still follow
                    pass

    def follow_idle(self, timeout: float = 10.0) -> bool:
        """Block until the follow changes queued so far have been applied (tests)."""
        done = threading.Event()
        self._follow.put(done)
        return done.wait(timeout)

    def step_shown(self, session: Session) -> None:
        """``session`` shows another step: encode it in the background soon."""
        if self.background is not None:
            self.background.step_shown(session)

    def problems_markdown(self) -> str:
        """The files that could not be opened with the others, for every page's status line."""
        if not self.problems:
            return ""
        return "".join(f"  \n**not opened:** `{p}`: {why}" for p, why in self.problems)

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

    # -- the current session's parts (see :attr:`session`) ----------------------------------------
    @property
    def state(self) -> ViewerState:
        return self.session.state

    @property
    def episode(self) -> ViewerEpisode | None:
        return self.session.episode

    @property
    def record(self) -> Any:
        return self.session.record

    @property
    def scene(self) -> Any:
        return self.session.scene

    @property
    def status(self) -> Any:
        return self.session.status

    @property
    def playback(self) -> Any:
        return self.session.playback

    @property
    def layers(self) -> Any:
        return self.session.layers

    @property
    def views(self) -> Any:
        return self.session.views

    @property
    def imagine(self) -> Any:
        return self.session.imagine

    @property
    def plot(self) -> Any:
        return self.session.plot

    @property
    def summary(self) -> Any:
        return self.session.summary

    @property
    def compare(self) -> Any:
        return self.session.compare

    @property
    def layer_panel(self) -> Any:
        return self.session.layer_panel

    @property
    def tabs(self) -> Any:
        return self.session.tabs

    @property
    def evaluation(self) -> Any:
        return self.session.evaluation

    @property
    def shown(self) -> tuple[Any, int, int | None] | None:
        return self.session.shown

    @property
    def recoloured(self) -> tuple[Any, NDArray[np.float64], str] | None:
        return self.session.recoloured

    @property
    def last_draw_seconds(self) -> float:
        return self.session.last_draw_seconds

    def _step_context(self) -> Any:
        return self.session._step_context()

    def set_episode(self, index: int) -> None:
        """Show episode ``index`` from its first step, framed (in :attr:`session`)."""
        self.session.set_episode(index)

    def frame(self, ep: ViewerEpisode | None) -> None:
        """Frame ``ep`` in :attr:`session`'s browser (see :meth:`Session.frame`)."""
        self.session.frame(ep)

    def set_step(self, i: int, from_slider: bool = False, new_episode: bool = False) -> None:
        """Show step ``i`` (clamped) of :attr:`session`'s episode."""
        self.session.set_step(i, from_slider=from_slider, new_episode=new_episode)

    def select_candidate(self, k: int | None) -> None:
        self.session.select_candidate(k)

    def set_playing(self, playing: bool) -> None:
        self.session.set_playing(playing)

    def refresh(self) -> None:
        self.session.refresh()

    def recolour_candidates(self, scores: NDArray[np.float64] | None, what: str) -> None:
        self.session.recolour_candidates(scores, what)

    # -- more episodes --------------------------------------------------------------------------
    def add_episode(self, ep: ViewerEpisode, show: bool = True, session: Session | None = None) -> int:
        """Add an episode (a live run, a recording opened from the Evaluation tab) to every tab's
        recording dropdown; returns its index. ``show``: show it in ``session`` (default: a live
        run in every session, anything else in :attr:`session`)."""
        with self._lock:
            ep.label = unique_label(ep.label, [e.label for e in self.episodes])
            self.episodes.append(ep)
            idx = len(self.episodes) - 1
            sessions = self.all_sessions()
        for s in sessions:
            s.sync_labels()
        if show:
            targets = [session] if session is not None else sessions if ep.live else [self.session]
            for s in targets:
                s.set_episode(idx, propagate=session is not None)
        return idx

    def episode_changed(self, ep: ViewerEpisode) -> None:
        """A live episode got a start, a step or its end: every session showing it updates."""
        for s in self.all_sessions():
            s.episode_changed(ep)

    # -- lifetime -------------------------------------------------------------------------------
    def wait_for_client(self, timeout: float = 30.0) -> bool:
        """Block until a browser is connected and its session is built (True) or ``timeout``
        seconds pass (False)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            clients = self.server.get_clients()
            if clients and any(self.session_of(c) is not None for c in clients.values()):
                return True
            time.sleep(0.05)
        return False

    def serve_forever(self) -> None:
        """Block until interrupted (Ctrl-C), then close."""
        try:
            while not self.stopping.is_set():
                self.stopping.wait(0.5)
        finally:
            self.close()

    def close(self) -> None:
        """Stop the sessions, the background threads and the server (idempotent)."""
        if self._closed:
            return
        self.stopping.set()
        self._closed = True
        self._follow.put(None)
        for s in self.all_sessions():
            s.close()
        if self.background is not None:
            self.background.close()
        with _quiet(not self._verbose):  # "(viser) Server stopped"
            self.server.stop()

    def __enter__(self) -> ViewerApp:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
