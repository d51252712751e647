"""Live mode: a :class:`~acevis.core.protocols.Sink` that streams a running episode into the app.

``acevis run ... --view`` appends a :class:`LiveViewer` to the run's sinks. Its ``start`` /
``step`` / ``end`` only queue the message and return (the loop is never stalled by drawing); a
worker thread applies whatever has queued up and redraws once. Every episode started on the sink
becomes an entry of the recording dropdown.

``close()`` either stops the server at once or, with ``hold=True`` (default: when stdin is a
terminal), keeps the page up until Ctrl-C so the finished episode can still be inspected.
"""

from __future__ import annotations

import queue
import sys
import threading
from typing import Any

from acevis.core.records import EpisodeEnd, EpisodeStart, StepRecord
from acevis.viewer.episodes import ViewerEpisode, episode_label


class LiveViewer:
    """The viewer as a sink (see module docstring).

    port/host: where to serve (127.0.0.1 by default; port 0 = any free port); ``url`` says where
    it ended up. ``scorers``/``notes`` as :class:`acevis.viewer.app.ViewerApp` (default: the
    shipped model if its checkpoint loads, and information gain). ``hold``: what ``close`` does
    (see module docstring).
    """

    def __init__(self, port: int = 8080, host: str = "127.0.0.1", scorers: list[Any] | None = None,
                 notes: list[str] | None = None, hold: bool | None = None, verbose: bool = False) -> None:
        from acevis.viewer.app import ViewerApp

        self.app = ViewerApp([], host=host, port=port, scorers=scorers, notes=notes, verbose=verbose)
        self.url = self.app.url
        self.hold = sys.stdin.isatty() if hold is None else bool(hold)
        self.episodes: list[ViewerEpisode] = []
        self._q: queue.Queue[tuple[str, Any]] = queue.Queue()
        self._error: BaseException | None = None
        self._closed = False
        self._worker = threading.Thread(target=self._run, name="acevis-live-viewer", daemon=True)
        self._worker.start()

    # -- Sink -----------------------------------------------------------------------------------
    def start(self, msg: EpisodeStart) -> None:
        self._q.put(("start", msg))

    def step(self, record: StepRecord) -> None:
        self._q.put(("step", record))

    def end(self, msg: EpisodeEnd) -> None:
        self._q.put(("end", msg))

    def close(self) -> None:
        """Apply what is queued, then stop the server (after Ctrl-C when holding)."""
        if self._closed:
            return
        self._closed = True
        self._q.put(("stop", None))
        self._worker.join(timeout=30.0)
        try:
            if self.hold:
                ep = self.episodes[-1] if self.episodes else None
                what = f"{ep.end.outcome.value}, {ep.n_steps} views" if ep is not None and ep.end else "no episode ended"
                print(f"episode finished ({what}); the viewer stays open at {self.url}: Ctrl-C to quit",
                      file=sys.stderr, flush=True)
                try:
                    self.app.serve_forever()
                except KeyboardInterrupt:
                    pass
        finally:
            self.app.close()

    # -- worker ---------------------------------------------------------------------------------
    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until every queued message has been applied (tests)."""
        done = threading.Event()
        self._q.put(("flush", done))
        return done.wait(timeout)

    def _apply(self, kind: str, msg: Any, touched: set[int]) -> None:
        if kind == "start":
            ep = ViewerEpisode(episode_label(msg), msg, live=True)
            self.episodes.append(ep)
            self.app.add_episode(ep, show=True)
            touched.add(id(ep))
            return
        if not self.episodes:
            return  # a step or end without a start: nothing to attach it to
        ep = self.episodes[-1]
        with ep.lock:
            if kind == "step":
                ep.steps.append(msg)
            elif kind == "end":
                ep.end = msg
                ep.live = False
            ep.version += 1
        touched.add(id(ep))

    def _run(self) -> None:
        stop = False
        while not stop:
            kind, msg = self._q.get()
            batch = [(kind, msg)]
            while True:  # coalesce whatever queued up while we drew
                try:
                    batch.append(self._q.get_nowait())
                except queue.Empty:
                    break
            touched: set[int] = set()
            flushes = []
            for k, m in batch:
                if k == "stop":
                    stop = True
                elif k == "flush":
                    flushes.append(m)
                else:
                    try:
                        self._apply(k, m, touched)
                    except Exception as e:  # keep the run going; show nothing rather than crash it
                        self._error = e
            for ep in self.episodes:
                if id(ep) in touched:
                    try:
                        self.app.episode_changed(ep)
                    except Exception as e:
                        self._error = e
            for f in flushes:
                f.set()
