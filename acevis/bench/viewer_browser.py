"""The browser half of the viewer benchmark: "imagine" click -> result in real headless Chromium.

Timestamps come from both ends on the same clock (``time.time()`` in Python, ``Date.now()`` in the
page): the page records when its pointerdown fires, when the result text enters the DOM
(MutationObserver) and the next animation frame after that (painted); the server records when
the callback starts and when it hands the text to viser. So each click splits into
click -> event handled in the page (the page's main thread: WebGL frames), page -> server
callback (websocket), server (model + images), server -> text in the page, and text -> painted.
Playwright's own "visible" polling is not used for timing (it adds seconds of its own).

The headline number starts at the page's pointerdown (what a user's click is); Playwright's own
dispatch before it is reported apart. Warm: the same step again (the TSDF is encoded, torch's kernels are warm): the <= 0.5 s target.
Cold: a step the app has not encoded yet, clicked at once (the background encode races the click).
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

from acevis.bench import BenchResult

AREA = "viewer"

PROBE_JS = """() => {
  const t = {down: 0, text: 0, painted: 0};
  window.__acevis_t = t;
  if (window.__acevis_obs) window.__acevis_obs.disconnect();
  const obs = new MutationObserver(() => {
    if (t.text) return;
    const hit = [...document.querySelectorAll('strong')].some(e => /^score [0-9.-]/.test(e.textContent));
    if (hit) { t.text = Date.now(); requestAnimationFrame(() => { t.painted = Date.now(); }); }
  });
  obs.observe(document.body, {subtree: true, childList: true, characterData: true});
  window.__acevis_obs = obs;
  if (!window.__acevis_down) {
    window.__acevis_down = true;
    document.addEventListener('pointerdown', () => { window.__acevis_t.down = Date.now(); }, true);
  }
}"""

IDLE_JS = """async () => {
  let frames = 0; const t0 = performance.now();
  await new Promise(res => { function f() { frames++; if (performance.now() - t0 < 3000) requestAnimationFrame(f); else res(); }
                              requestAnimationFrame(f); });
  return frames / ((performance.now() - t0) / 1000);
}"""


def _click_once(page: Any, app: Any, button: Any, timeout: float = 60.0) -> dict[str, float] | None:
    """One click; seconds from the click of each stage, or None when no result came."""
    from acevis.viewer.headless import click

    app.imagine.result.content = ""
    page.wait_for_timeout(300)
    page.evaluate(PROBE_JS)
    off = time.time() - time.perf_counter()  # perf_counter stamps of the panel -> wall clock
    t0 = time.time()
    click(button)
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        t = page.evaluate("() => window.__acevis_t")
        if t["painted"]:
            break
        page.wait_for_timeout(20)
    else:
        return None
    st = app.imagine.last_timing
    if not {"received", "text"} <= set(st):
        return None
    return {"handled": t["down"] / 1e3 - t0, "received": st["received"] + off - t0, "text_sent": st["text"] + off - t0,
            "text_in_page": t["text"] / 1e3 - t0, "painted": t["painted"] / 1e3 - t0,
            "model": st.get("scored", st["text"]) - st["received"]}


def _stats(xs: list[float]) -> str:
    return f"p90 {1e3 * float(np.percentile(xs, 90)):.0f} ms, n={len(xs)}"


def imagine_in_browser(app: Any, which: str, reps: int) -> list[BenchResult]:
    """The benchmark (see module docstring) on ``app`` (an episode with several steps loaded)."""
    from acevis.viewer.headless import (
        BrowserUnavailable,
        check_browser,
        chromium_page,
        dismiss_notifications,
        open_tab,
    )

    try:
        check_browser()
    except BrowserUnavailable as e:
        return [BenchResult(AREA, "imagine click to result in the browser", float("nan"), "ms", f"skipped: {e}")]
    ep = app.episode
    warm: list[dict[str, float]] = []
    cold: list[dict[str, float]] = []
    with chromium_page(app.url, 1400, 1000) as page:
        app.wait_for_client(60)
        page.get_by_text(ep.label).first.wait_for(timeout=120000)
        dismiss_notifications(page)
        open_tab(page, "Imagine")
        button = page.get_by_role("button", name="imagine", exact=True)
        button.wait_for(timeout=120000)
        page.wait_for_timeout(2000)
        fps = float(page.evaluate(IDLE_JS))
        app.set_step(0)
        page.wait_for_timeout(1500)
        _click_once(page, app, button)  # the first click of the page: not counted
        for _ in range(reps):
            r = _click_once(page, app, button)
            if r is not None:
                warm.append(r)
        for r_i in range(min(reps, ep.n_steps - 1)):
            app.set_step(1 + r_i)  # then click at once: the background encode has not finished
            r = _click_once(page, app, button)
            if r is not None:
                cold.append(r)
    out = [BenchResult(AREA, "idle page: animation frames per second", fps, "1/s",
                       "headless Chromium, SwiftShader (CPU) WebGL; the page re-renders once a second when idle")]
    for name, rows in (("warm (step encoded)", warm), ("first click on a new step", cold)):
        if not rows:
            out.append(BenchResult(AREA, f"imagine, {name}: click -> result painted", float("nan"), "ms", "no result"))
            continue

        def med(stage: Any, rows: list[dict[str, float]] = rows) -> float:
            """Median over clicks of one stage's duration (per click, then the median)."""
            return 1e3 * statistics.median(stage(r) for r in rows)

        out += [
            BenchResult(AREA, f"imagine, {name}: click -> result painted in the page",
                        med(lambda r: r["painted"] - r["handled"]), "ms",
                        f"{_stats([r['painted'] - r['handled'] for r in rows])}; from the page's pointerdown; "
                        f"target <= 500 ms warm; {which}"),
            BenchResult(AREA, f"  {name}: Playwright's click -> pointerdown in the page", med(lambda r: r["handled"]),
                        "ms", "the test driver's dispatch, and a WebGL frame in progress (not part of the app)"),
            BenchResult(AREA, f"  {name}: page -> server callback", med(lambda r: r["received"] - r["handled"]), "ms",
                        "websocket"),
            BenchResult(AREA, f"  {name}: server: scorer call", med(lambda r: r["model"]), "ms",
                        "encode (if not done in the background yet) + decoders"),
            BenchResult(AREA, f"  {name}: server: callback -> text handed to viser",
                        med(lambda r: r["text_sent"] - r["received"]), "ms", "scorer + text"),
            BenchResult(AREA, f"  {name}: server -> text in the page", med(lambda r: r["text_in_page"] - r["text_sent"]),
                        "ms", "websocket + React"),
            BenchResult(AREA, f"  {name}: text -> painted", med(lambda r: r["painted"] - r["text_in_page"]), "ms",
                        "the next animation frame (a WebGL frame of the scene)"),
        ]
    return out
