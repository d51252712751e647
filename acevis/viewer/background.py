"""The app's background threads: the encoder (the step a session has just shown has its TSDF
encoded shortly after, so "imagine" pays only the decoders) and a one-off warm-up (each scorer
once on the first step: torch's start-up costs). Playback runs in each session
(:meth:`acevis.viewer.session.Session.set_playing`). Daemons; errors are swallowed here and shown
when the user clicks."""

from __future__ import annotations

import threading
from typing import Any


class Background:
    """The threads of ``app`` (a :class:`~acevis.viewer.app.ViewerApp`); ``warm``: encode and warm
    up (off: nothing runs in the background)."""

    def __init__(self, app: Any, warm: bool) -> None:
        self.app = app
        self.warm = warm
        self.stop = threading.Event()
        self._shown = threading.Event()
        self._latest: Any = None
        self._threads = [threading.Thread(target=self._prepare, name="acevis-viewer-prepare", daemon=True)]
        if warm:
            self._threads.append(threading.Thread(target=self.warm_up, name="acevis-viewer-warm-up", daemon=True))
        for t in self._threads:
            t.start()

    def step_shown(self, session: Any = None) -> None:
        """``session`` (default: the app's current one) shows another step: encode it soon."""
        self._latest = session
        self._shown.set()

    def _prepare(self) -> None:
        while not self.stop.is_set():
            if not self._shown.wait(0.5):
                continue
            self._shown.clear()
            if not self.warm:
                continue
            self.stop.wait(0.3)  # let a scrub settle first
            if self._shown.is_set():
                continue
            session = self._latest or self.app.session
            try:
                if not getattr(session, "closed", False):
                    session.imagine.prepare()
            except Exception:  # reported when the user clicks
                pass

    def warm_up(self) -> None:
        """Score the home session's step's camera view once with every scorer (fills the feature
        cache and torch's kernels)."""
        ctx = self.app.home._step_context()
        if ctx is None:
            return
        for s in self.app.scorers:
            if self.stop.is_set():
                return
            try:
                s.score(ctx.key, ctx.record, ctx.bbox, ctx.record.observation.T_world_cam[None], start=ctx.start)
            except Exception:
                pass

    def close(self, timeout: float = 2.0) -> None:
        """Stop and join (each at most ``timeout`` seconds: a daemon must not hold up Ctrl-C)."""
        self.stop.set()
        for t in self._threads:
            t.join(timeout=timeout)
