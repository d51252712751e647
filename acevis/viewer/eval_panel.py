"""The Evaluation tab: an ``acevis eval`` folder's episodes as a sortable, filterable, paged table
of row buttons, and what a click on a row does (the result plots and table are in the dashboard,
:mod:`acevis.viewer.dashboard`).

A click on a row replays that episode's recording; a row without one is re-run once with logging
(:mod:`acevis.viewer.rerun_episode`: the evaluation's own worker, seeded) and then replayed. "compare
on this seed" opens the selected row's episode and another policy's episode on the same seed side by
side (:mod:`acevis.viewer.compare`), re-running whichever lacks a recording. Only one page of rows
exists in the GUI at a time (:attr:`EvalPanel.page_size` buttons, relabelled per page).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import numpy as np

from acevis.viewer.evaluation import SORT_KEYS, EvalFolder, EvalRow, Page

PAGE_SIZE = 15
"""Rows per page of the table."""


def row_label(r: EvalRow) -> str:
    """A row button's text: the table's columns in order, then what a click does."""
    q = "–" if np.isnan(r.best_quality) else f"{r.best_quality:.3f}"
    t = "–" if np.isnan(r.episode_time) else f"{r.episode_time:.1f} s"
    act = "▶" if r.recording is not None else "↻"
    return f"{act} {r.policy} · {r.seed} · {r.outcome} · {r.n_views}v · q {q} · {t}"


def summary_html(folder: EvalFolder) -> str:
    """Per policy: episodes, success rate, failures, aborts and recorded episodes (one line each)."""
    import html

    counts = folder.counts()
    cell = 'style="padding:1px 6px;text-align:right"'
    heads = ("policy", "N", "SR", "failed", "aborted", "recorded")
    rows = []
    for p in folder.policies:
        c = counts.get(p, {})
        n = sum(c.values())
        rec = sum(1 for r in folder.rows if r.policy == p and r.recording is not None)
        vals = (p, str(n), f"{100 * c.get('success', 0) / max(n, 1):.0f} %", str(c.get("failure", 0)),
                str(c.get("aborted", 0)), str(rec))
        rows.append("<tr>" + "".join(f"<td {cell}>{html.escape(v)}</td>" for v in vals) + "</tr>")
    return (f"<div><b>{html.escape(str(folder.path))}</b> · {len(folder.rows)} episodes · "
            f"{len(folder.policies)} policies</div><div style=\"overflow-x:auto\"><table style=\"border-collapse:"
            f"collapse;white-space:nowrap;font-size:12px;font-variant-numeric:tabular-nums\"><thead><tr>"
            + "".join(f"<th {cell}>{h}</th>" for h in heads) + "</tr></thead><tbody>" + "".join(rows)
            + "</tbody></table></div>")


class EvalPanel:
    """The Evaluation tab (see module docstring).

    ``open_row(row)``: replay a row that has a recording (the app loads and shows it);
    ``rerun(row)``: re-run a row with logging (returns a message); ``compare(a, b)``: show two
    rows side by side. The callbacks run on a worker thread (one action at a time).
    """

    def __init__(self, gui: Any, folder: EvalFolder, open_row: Callable[[EvalRow], None],
                 rerun: Callable[[EvalRow], str], compare: Callable[[EvalRow, EvalRow], None],
                 page_size: int = PAGE_SIZE) -> None:
        self.folder = folder
        self.page_size = page_size
        self._open, self._rerun, self._compare = open_row, rerun, compare
        self._busy = threading.Lock()
        self._worker: threading.Thread | None = None
        self._pending: Callable[[], None] | None = None
        self.page: Page | None = None
        self.selected: EvalRow | None = None
        self.last_action = ""
        gui.add_html(summary_html(folder))
        fams = f', "{folder.families[0]} success"' if getattr(folder, "families", None) else ""
        self.filter = gui.add_text("filter", initial_value="", hint='e.g. "ace-nbv failures", "views>=3 aborted", '
                                   f'"1000003", "recorded"{fams}')
        self.sort = gui.add_dropdown("sort by", tuple(SORT_KEYS), initial_value="seed")
        self.descending = gui.add_checkbox("descending", initial_value=False)
        self.status = gui.add_markdown("")
        with gui.add_folder("episodes", expand_by_default=True):
            gui.add_markdown("▶ replay · ↻ re-run with logging, then replay  \npolicy · seed · outcome · #views (v) · "
                             "best quality · episode time")
            self.buttons = [gui.add_button(f"row {i}", visible=False) for i in range(page_size)]
            self.prev = gui.add_button("previous page", icon="chevron-left")
            self.next = gui.add_button("next page", icon="chevron-right")
        self.details = gui.add_markdown("*click a row: it replays the episode (or re-runs it with logging first)*")
        self.compare_with = gui.add_dropdown("compare on this seed with", ("(pick a row first)",),
                                             initial_value="(pick a row first)", disabled=True)
        self.compare_btn = gui.add_button("compare side by side", icon="columns", disabled=True,
                                          hint="the selected row and this policy on the same seed, steps linked")
        self.show_dashboard = gui.add_button("show the dashboard", icon="chart-dots",
                                             hint="the result charts, every plot and table.md, left of the 3D view")
        for i, b in enumerate(self.buttons):
            b.on_click(self._row_cb(i))
        self.filter.on_update(lambda _e: self.refresh(0))
        self.sort.on_update(lambda _e: self.refresh(0))
        self.descending.on_update(lambda _e: self.refresh(0))
        self.prev.on_click(lambda _e: self.refresh((self.page.page if self.page else 0) - 1))
        self.next.on_click(lambda _e: self.refresh((self.page.page if self.page else 0) + 1))
        self.compare_btn.on_click(lambda _e: self._in_background(self._do_compare))
        self.refresh(0)

    def refresh(self, page: int) -> Page:
        """Query the folder with the filter and sort on screen and show page ``page``."""
        pg = self.folder.query(str(self.filter.value), str(self.sort.value), bool(self.descending.value), page,
                               self.page_size)
        self.page = pg
        for b, r in zip(self.buttons, pg.rows + [None] * (self.page_size - len(pg.rows)), strict=True):
            b.visible = r is not None
            if r is not None:
                b.label = row_label(r)
                b.color = "green" if r.outcome == "success" else "red" if r.outcome == "failure" else "gray"
        self.prev.disabled = pg.page <= 0
        self.next.disabled = pg.page >= pg.pages - 1
        problems = "  \n".join(f"**{p}**" for p in pg.problems)
        self.status.content = (f"{pg.total} of {len(self.folder.rows)} episodes match · page {pg.page + 1} of "
                               f"{pg.pages}" + (f"  \n{problems}" if problems else ""))
        return pg

    def _row_cb(self, i: int) -> Callable[[Any], None]:
        def cb(_e: Any) -> None:
            if self.page is not None and i < len(self.page.rows):
                self.click(self.page.rows[i])

        return cb

    def click(self, row: EvalRow, wait: bool = False) -> None:
        """What a click on ``row`` does: select it, then replay it (re-running it first when it has
        no recording). ``wait``: block until done (tests)."""
        self.selected = row
        others = [r for r in self.folder.same_seed(row)]
        opts = tuple(f"{r.policy} ({r.outcome})" for r in others) or ("(no other policy on this seed)",)
        self.compare_with.options = opts
        self.compare_with.value = opts[0]
        self.compare_with.disabled = self.compare_btn.disabled = not others
        self.details.content = _details(row)
        self._in_background(lambda: self._do_open(row), wait)

    def _in_background(self, fn: Callable[[], None], wait: bool = False) -> None:
        """Run ``fn`` on a worker thread; a click while one runs is kept and run next (the latest
        wins), never dropped. ``wait``: block until the queue is done (tests)."""
        with self._busy:
            if self._worker is not None and self._worker.is_alive():
                self._pending = fn
                if wait:
                    worker = self._worker
                else:
                    return
            else:
                worker = threading.Thread(target=self._drain, args=(fn,), name="acevis-eval-click", daemon=True)
                self._worker = worker
                worker.start()
        if wait:
            worker.join()

    def _drain(self, fn: Callable[[], None] | None) -> None:
        while fn is not None:
            try:
                fn()
            except Exception as e:  # shown in the panel, not lost in a server log
                self.last_action = f"failed: {type(e).__name__}: {e}"
                self.details.content += f"  \n**{self.last_action}**"
            with self._busy:
                fn, self._pending = self._pending, None
                if fn is None:
                    self._worker = None

    def _ensure_recording(self, row: EvalRow) -> None:
        if row.recording is None:
            self.details.content = _details(row) + f"  \n*re-running {row.policy} seed {row.seed} with logging "\
                                   "(the evaluation's worker, seeded) ...*"
            msg = self._rerun(row)
            self.details.content = _details(row) + f"  \n{msg}"
            self.refresh(self.page.page if self.page else 0)

    def _do_open(self, row: EvalRow) -> None:
        self._ensure_recording(row)
        self._open(row)
        self.last_action = f"opened {row.policy} seed {row.seed}"

    def _do_compare(self) -> None:
        a = self.selected
        if a is None:
            return
        others = self.folder.same_seed(a)
        names = [f"{r.policy} ({r.outcome})" for r in others]
        if str(self.compare_with.value) not in names:
            return
        b = others[names.index(str(self.compare_with.value))]
        self._ensure_recording(a)
        self._ensure_recording(b)
        self._compare(a, b)
        self.last_action = f"compared {a.policy} and {b.policy} on seed {a.seed}"


def _details(r: EvalRow) -> str:
    keys = ("policy", "seed", "episode", "outcome", "n_views", "stop_reason", "best_quality", "executed_quality",
            "planning_time", "episode_time", "step_best_quality", "step_chosen_score", "error")
    cells = [f"| {k} | {r.raw.get(k, '')} |" for k in keys if r.raw.get(k, "") != ""]
    rec = f"`{r.recording}`" if r.recording is not None else "none (not logged): a click re-runs it with logging"
    return "| | |\n|---|---|\n" + "\n".join(cells) + f"\n| recording | {rec} |"


def read_png(path: Any) -> Any:
    """The PNG at ``path`` as an (h, w, 3) uint8 array."""
    from PIL import Image

    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))
