"""Browsing an evaluation in real headless Chromium: `acevis view EVAL_DIR` shows the table and the
dashboard (charts left of the 3D view; a click on a point opens its episode); typing a
filter narrows the rows, a click on a recorded row replays it, a click on an unrecorded row
re-runs it with logging and replays that, and two policies on one seed open side by side with
linked step sliders."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from browser import chromium_available, chromium_page, free_port, untrained_model_scorer, wait_until
from test_eval_fixtures import SeededSource, policy_factory

from acevis.core.loop import LoopConfig
from acevis.eval.runner import evaluate
from acevis.eval.spec import EvalConfig
from acevis.viewer.headless import click, open_tab, text_box

SOURCE = "test_eval_fixtures:SeededSource"
pytestmark = [
    pytest.mark.browser,
    pytest.mark.skipif(not chromium_available(), reason="needs /usr/bin/chromium and playwright (make setup-browser)"),
]


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    cfg = EvalConfig(policies=["fixed-traj", "breyer-ig"], episodes=4, workers=0, loop=LoopConfig(t_max=3),
                     log="failures", source=SOURCE)
    evaluate(cfg, out, source_factory=SeededSource, policy_factory=policy_factory, progress=False)
    return out


def shown(page, text):
    """The first *visible* element with ``text`` (a string or a regex)."""
    return page.get_by_text(text).locator("visible=true").first


def buffer_state(server) -> dict:
    """How far each connected page's stream has got through viser's broadcast buffer (a page that
    is not sent new messages has a cursor far below the counter)."""
    buf = server._websock_server._broadcast_buffer
    ev = buf.message_event
    return {"pushed": buf.message_counter, "cursors": dict(buf.generator_cursors), "event set": ev.is_set(),
            "waiters": len(ev._waiters), "atomic": buf.atomic_counter}


def page_state(page, app=None) -> dict:
    """What the page and the server show, for a failure message or a warning."""
    info: dict = {}
    try:
        info["hidden"] = page.evaluate("document.hidden")
        info["page text"] = page.evaluate("document.body.innerText")[-1500:]
    except Exception as e:  # a crashed page cannot be evaluated
        info["page"] = f"not answering: {e}"
    if app is not None:
        info["server status"] = app.status.content
        try:
            info["server buffer"] = buffer_state(app.server)
        except AttributeError as e:  # another viser version: the rest of the report still counts
            info["server buffer"] = f"unreadable: {e}"
    info["console"] = getattr(page, "acevis_console", [])[-20:]
    return info


def see(page, text, app=None) -> None:
    """Wait until the page shows ``text``; else fail with what the page and the server showed."""
    try:
        shown(page, text).wait_for()
    except Exception as e:
        raise AssertionError(f"the page never showed {text!r}: {page_state(page, app)}") from e


def filter_rows(page, box, text: str, want: list) -> None:
    """Type ``text`` into the filter and wait until the page lists exactly the rows ``want``: the
    count line alone can be the previous filter's, and a click on a row button before the page
    relabels it would open the row now behind that button."""
    from acevis.viewer.eval_panel import row_label

    box.fill(text)
    box.press("Enter")
    see(page, f"{len(want)} of 8 episodes match")
    labels = sorted(row_label(r) for r in want)
    assert wait_until(lambda: sorted(t.strip() for t in row_buttons(page).all_inner_texts()) == labels, 60), \
        (text, row_buttons(page).all_inner_texts(), labels)


def drawn(app) -> bool:
    """Whether the app has drawn a step of the episode it shows (the panels then carry its label)."""
    ep = app.episode
    return ep is not None and app.shown is not None and app.shown[0] == ep.key


def row_buttons(page, policy: str = ""):
    return page.get_by_role("button", name=re.compile(rf"^[▶↻] {re.escape(policy)}.* · (\d+\.\d s|–)$"))


def test_filter_click_replay_rerun_and_compare_in_the_page(eval_dir):
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.evaluation import EvalFolder

    folder = EvalFolder(eval_dir)
    app = ViewerApp([], port=free_port(), scorers=[untrained_model_scorer()], warm_up=False, evaluation=folder,
                    eval_factories={"policy_factory": policy_factory, "trusted_source": SOURCE})
    panel = app.evaluation.panel
    try:
        with chromium_page(app.url, width=1400, height=900) as page:
            assert app.wait_for_client(30)
            shown(page, "8 of 8 episodes match").wait_for()
            assert row_buttons(page).count() == 8
            box = text_box(page)  # the filter (not a number input, not viser's server address)
            want = [r for r in folder.rows if r.policy == "fixed-traj" and r.outcome == "failure"]
            filter_rows(page, box, "fixed-traj failures", want)

            row = next(r for r in folder.rows if r.recording is not None)  # a recorded row: replayed
            filter_rows(page, box, str(row.seed), [r for r in folder.rows if r.seed == row.seed])
            click(row_buttons(page, row.policy).first)
            assert wait_until(lambda: app.episode is not None and app.episode.start.setup.seed == row.seed, 120), \
                panel.last_action
            assert wait_until(lambda: drawn(app), 300)  # the server drew its first step (slow on a busy machine)
            see(page, re.compile(rf"{row.policy} · seed {row.seed} · {row.outcome}"), app)

            other = folder.same_seed(row)[0]
            page.get_by_role("button", name="compare side by side").wait_for()
            click(page.get_by_role("button", name="compare side by side"))
            assert wait_until(lambda: app.compare.active, 300), panel.last_action  # may re-run `other` first
            assert app.compare.episode.start.policy == other.policy and other.recording is not None
            open_tab(page, "Compare")
            assert app.compare.side in ("left", "right")  # from this page's camera
            see(page, re.compile(rf"{app.compare.side}: {re.escape(app.compare.episode.label)}"), app)
            main = page.get_by_role("slider").first
            main.focus()
            main.press("End")  # the main slider in the page: the compared episode follows
            last = app.episode.n_steps - 1
            assert wait_until(lambda: app.state.step == last, 30)
            assert wait_until(lambda: app.compare.step == min(last, app.compare.episode.n_steps - 1), 30)

            fresh = next((r for r in folder.rows if r.recording is None), None)  # an unrecorded row: re-run
            if fresh is not None:
                open_tab(page, "Evaluation")
                filter_rows(page, box, f"{fresh.policy} {fresh.seed}", [fresh])
                click(row_buttons(page, fresh.policy).first)
                assert wait_until(lambda: app.episode is not None and app.episode.start.policy == fresh.policy
                                  and app.episode.start.setup.seed == fresh.seed, 300), panel.last_action
                assert fresh.recording is not None and fresh.recording.is_file()
                see(page, re.compile(r"re-run reproduced the evaluation's episode"), app)
    finally:
        app.close()


CLICK_TARGET_JS = """() => {
  const gd = document.querySelector('.js-plotly-plot');
  const t = gd.data.findIndex(tr => tr.name === 'failure');
  const [policy, seed] = gd.data[t].customdata[0].split(' ');
  return [t, 0, `${policy} · seed ${seed}`];
}"""
"""(trace, point, label) of the first failure's point in the episode chart."""


def test_acevis_view_on_an_eval_folder_opens_the_table(eval_dir):
    port = free_port()
    exe = shutil.which("acevis", path=str(Path(sys.executable).parent)) or "acevis"
    proc = subprocess.Popen([exe, "view", str(eval_dir), "--port", str(port), "--no-model"], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"})
    out: list[str] = []
    err: list[str] = []
    # both pipes read all along: a full pipe would block the server's prints, and with them the server
    readers = [threading.Thread(target=lambda f=f, sink=sink: sink.extend(f), daemon=True)
               for f, sink in ((proc.stdout, out), (proc.stderr, err))]
    for r in readers:
        r.start()
    try:
        url = None
        t_end = time.monotonic() + 120
        while url is None and time.monotonic() < t_end and proc.poll() is None:
            m = re.search(r"acevis viewer at (http://\S+?):? ", "".join(out))
            url = m.group(1) if m else None
            time.sleep(0.1)
        assert url is not None, "".join(err)
        with chromium_page(url, width=1600, height=1000) as page:
            shown(page, "8 of 8 episodes match").wait_for()
            assert row_buttons(page).count() == 8
            shown(page, "pick an episode in the dashboard or the Evaluation tab").wait_for()
            assert page.get_by_role("slider", name="step").count() == 0  # no step controls for no episode
            # the dashboard: interactive charts in the main area, left of the 3D view
            page.locator(".js-plotly-plot").nth(3).wait_for()
            box = page.locator(".js-plotly-plot").first.bounding_box()
            assert box["x"] < 200 and box["width"] > 600, box  # docked left, wide
            # a click on a failure's point (recorded: --log failures) opens that episode
            trace, point, label = page.evaluate(CLICK_TARGET_JS)
            dot = page.locator(".js-plotly-plot").first.locator(".scatterlayer .trace").nth(trace).locator(".point")
            dot.nth(point).click(force=True)
            shown(page, re.compile(rf"{re.escape(label)} · failure \(row \d+\)")).wait_for()
            assert page.evaluate("window.acevisPlotClicks") == 1
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(90)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        for r in readers:
            r.join(10)
        for f in (proc.stdout, proc.stderr):
            if f is not None:
                f.close()
    text = "".join(err)
    assert "8 episodes of fixed-traj, breyer-ig" in " ".join(text.split()), text  # rich wraps the line
