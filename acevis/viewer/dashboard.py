"""The evaluation dashboard: an ``acevis eval`` folder's results in the main area of the page, in
a wide panel docked left of the 3D view: the charts (interactive, :mod:`acevis.viewer.dashboard_charts`;
hover for the seed, click a point to open its episode), every other plot the evaluation wrote, and
``table.md`` as real tables (:mod:`acevis.viewer.md_html`).

An episode opened here (or from the Evaluation tab) minimizes the panel to its rail, so the 3D
view has the page; "show the dashboard" in the Evaluation tab brings it back. The "open episode"
box takes ``<policy> <seed>`` (typed, or typed by a click on a chart point,
:mod:`acevis.viewer.plot_clicks`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from acevis.viewer.evaluation import EvalFolder, EvalRow
from acevis.viewer.plot_clicks import OPEN_LABEL

PANEL_WIDTH = 880
"""Width of the docked dashboard (CSS pixels)."""
CHART_ASPECT = 0.42
"""Height / width of each chart (viser's page draws a Plotly chart ``width * aspect`` tall,
whatever its docstring says)."""


def find_row(folder: EvalFolder, text: str) -> EvalRow | str:
    """The row ``text`` names (``"<policy> <seed>"``, or ``"row <index>"``), or why none."""
    words = text.replace("·", " ").split()
    if len(words) == 2 and words[0] == "row" and words[1].isdigit():
        i = int(words[1])
        return folder.rows[i] if 0 <= i < len(folder.rows) else f"no row {i} (the evaluation has {len(folder.rows)})"
    if len(words) != 2 or not words[1].lstrip("-").isdigit():
        return f"{text!r}: type a policy and a seed, e.g. '{folder.rows[0].policy} {folder.rows[0].seed}'"
    policy, seed = words[0], int(words[1])
    for r in folder.rows:
        if r.policy == policy and r.seed == seed:
            return r
    if policy not in folder.policies:
        return f"no policy {policy!r} in this evaluation ({', '.join(folder.policies)})"
    f = folder.seed_problems(_seed_filter(seed))
    return f[0] if f else f"no episode of {policy} on seed {seed}"


def _seed_filter(seed: int) -> Any:
    from acevis.viewer.evaluation import Filter

    return Filter(compares=[("seed", "=", float(seed))])


class EvalDashboard:
    """The dashboard panel of one browser (see module docstring); ``open_row(row)`` opens an
    episode (the Evaluation tab's click: replay, or re-run and replay)."""

    def __init__(self, gui: Any, folder: EvalFolder, open_row: Callable[[EvalRow], None]) -> None:
        import viser

        from acevis.viewer.dashboard_charts import figures, other_plots
        from acevis.viewer.md_html import markdown_html

        self.folder = folder
        self._open_row = open_row
        self.minimized = False
        self.panel = gui.add_panel()
        self.charts: dict[str, Any] = {}
        with self.panel.add_tab("Results", icon=viser.Icon.CHART_DOTS):
            gui.add_markdown(f"**{folder.path}** · {len(folder.rows)} episodes of {', '.join(folder.policies)} · "
                             "hover a point for its seed, click it to open the episode")
            self.open_box = gui.add_text(OPEN_LABEL, initial_value="",
                                         hint="a policy and a seed, e.g. 'ace-nbv 1000003' (a click on a point of "
                                              "the episode chart types it); opens the episode in the 3D view")
            self.status = gui.add_markdown("")
            for name, fig in figures(folder):
                self.charts[name] = gui.add_plotly(fig, aspect=CHART_ASPECT)
        self.table_html = markdown_html(folder.table_md) if folder.table_md else ""
        with self.panel.add_tab("Table", icon=viser.Icon.TABLE):
            self.table = gui.add_html(self.table_html or "<p><i>this evaluation has no table.md</i></p>")
        self.plots = other_plots(folder)
        if self.plots:
            from acevis.viewer.eval_panel import read_png

            with self.panel.add_tab("More plots", icon=viser.Icon.PHOTO):
                for p in self.plots:
                    gui.add_image(read_png(p), label=p.name, format="png")
        self.panel.dock_left()
        self.panel.set_width(PANEL_WIDTH)
        self.open_box.on_update(lambda _e: self.open_text(str(self.open_box.value)))

    def open_text(self, text: str) -> EvalRow | None:
        """Open the episode ``text`` names (see :func:`find_row`); None (and the reason shown) when none."""
        if not text.strip():
            return None
        got = find_row(self.folder, text)
        if isinstance(got, str):
            self.status.content = f"**{got}**"
            return None
        self.status.content = f"opening {got.policy} seed {got.seed} ({got.outcome}) ..."
        self._open_row(got)
        return got

    def hide(self) -> None:
        """Minimize the panel: the 3D view gets the page (an episode is open)."""
        if not self.minimized:
            self.panel.minimize()
            self.minimized = True
        if self.open_box.value:
            self.open_box.value = ""  # the same point can be clicked again

    def show(self) -> None:
        """Bring the panel back."""
        self.panel.expand()
        self.minimized = False
