"""What the Evaluation tab's clicks do to the app: open a row's recording as an episode (once;
again it is just shown), re-run a row with logging, and put two rows side by side; the
evaluation's dashboard (:mod:`acevis.viewer.dashboard`) opens rows the same way and makes room for
the 3D view when one opens."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from acevis.viewer.eval_panel import EvalPanel
from acevis.viewer.evaluation import EvalFolder, EvalRow


class EvalLinks:
    """The Evaluation tab of ``app`` (a :class:`~acevis.viewer.session.Session`: a click opens the
    episode in that browser only) on ``folder`` (see module docstring); ``factories``:
    ``source_factory`` / ``policy_factory`` for re-runs (default: from config.json). Recordings are
    loaded once for every session (the app's ``opened_recordings``)."""

    def __init__(self, app: Any, gui: Any, folder: EvalFolder, factories: dict[str, Any]) -> None:
        self.app = app
        self.folder = folder
        self.factories = factories
        self._opened: dict[Path, Any] = getattr(getattr(app, "app", None), "opened_recordings", {})
        self.last_rerun: Any = None
        self.panel = EvalPanel(gui, folder, self.open_row, self.rerun, self.compare)
        from acevis.viewer.dashboard import EvalDashboard

        self.dashboard = EvalDashboard(gui, folder, lambda row: self.panel.click(row))
        self.panel.show_dashboard.on_click(lambda _e: self.dashboard.show())

    def episode_of(self, row: EvalRow) -> Any:
        """The :class:`~acevis.viewer.episodes.ViewerEpisode` of ``row``'s recording (loaded once)."""
        from acevis.viewer.episodes import load_recording

        if row.recording is None:
            raise ValueError(f"{row.policy} seed {row.seed} has no recording")
        path = row.recording.resolve()
        if path not in self._opened:
            ep = load_recording(path)
            ep.label = f"{row.policy} · seed {row.seed} · {row.outcome} (row {row.index})"
            self._opened[path] = ep
        return self._opened[path]

    def open_row(self, row: EvalRow) -> None:
        """Show ``row``'s episode (adding it to the recording dropdown the first time)."""
        ep = self.episode_of(row)
        app = self.app
        if ep in app.episodes:
            app.set_episode(app.episodes.index(ep))
        else:
            app.add_episode(ep, show=True)
        self.dashboard.hide()  # the 3D view gets the page

    def rerun(self, row: EvalRow) -> str:
        """Re-run ``row`` with logging; returns what happened (shown in the panel)."""
        from acevis.viewer.rerun_episode import rerun

        res = rerun(self.folder, row, self.factories.get("source_factory"), self.factories.get("policy_factory"),
                    self.factories.get("trusted_source"))
        self.last_rerun = res
        return res.describe(row)

    def compare(self, a: EvalRow, b: EvalRow) -> None:
        """``a``'s episode as the main one, ``b``'s beside it, step sliders linked."""
        self.open_row(a)
        app = self.app
        app.compare.show(self.episode_of(b), app.state.step, main=app.episode)
        app.frame(app.episode)
