"""The app's background threads: playback (the next step at the chosen rate), the encoder (the
shown step's TSDF encoded shortly after it is shown, so "imagine" pays only the decoders) and a
one-off warm-up (each scorer once on the first step: torch's start-up costs). Daemons; errors
are swallowed here and shown when the user clicks."""

from __future__ import annotations

import threading
from typing import Any


class Background:
    """The threads of ``app`` (a :class:`~acevis.viewer.app.ViewerApp`); ``warm``: encode and warm
    up (off: only playback runs)."""

    def __init__(self, app: Any, warm: bool) -> None:
        self.app = app
        self.warm = warm
        self.stop = threading.Event()
        self._shown = threading.Event()
        self._threads = [threading.Thread(target=self._play, name="acevis-viewer-play", daemon=True),
                         threading.Thread(target=self._prepare, name="acevis-viewer-prepare", daemon=True)]
        if warm:
            self._threads.append(threading.Thread(target=self.warm_up, name="acevis-viewer-warm-up", daemon=True))
        for t in self._threads:
            t.start()

    def step_shown(self) -> None:
        """Another step is on screen: encode it soon."""
        self._shown.set()

    def _play(self) -> None:
        app = self.app
        while not self.stop.is_set():
            fps = float(app.playback.fps.value) if app.state.playing else 4.0
            self.stop.wait(1.0 / max(fps, 0.1))
            ep = app.episode
            if not app.state.playing or ep is None:
                continue
            if app.state.step >= ep.n_steps - 1:
                if not ep.live:
                    app.set_playing(False)
                continue
            app.set_step(app.state.step + 1)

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
            try:
                self.app.imagine.prepare()
            except Exception:  # reported when the user clicks
                pass

    def warm_up(self) -> None:
        """Score the shown step's camera view once with every scorer (fills the feature cache and
        torch's kernels)."""
        ctx = self.app._step_context()
        if ctx is None:
            return
        for s in self.app.imagine.scorers:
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
