"""Screenshots of the viewer for the README, taken in headless Chromium like the end-to-end tests.

    python -m acevis.viewer.screenshots [PATH ...] [--out docs/images] [--step N] [--eval DIR]

PATH defaults to the bundled sample recording, scored with the shipped model. Writes
``viewer_replay.png`` (a step with its candidate views and legends, the chosen view's depth,
imagined depth and quality map), ``viewer_imagine.png`` (a query camera on a view the policy did
not choose and what the model imagines from it; the candidates re-scored, their frustums
recoloured), ``viewer_rescore.png`` (the re-scoring table: recorded, re-scored with the
recording's own config, difference, information gain), ``viewer_episode.png`` (the last step with
the executed grasp, the Plot tab) and, with an evaluation folder (default
``docs/results/table1`` when it exists), ``viewer_eval.png`` (its table filtered to "ace-nbv
failures") and ``viewer_dashboard.png`` (the folder alone, as ``acevis view DIR`` opens it: the
result charts left of the 3D view).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np


def _settle(page: Any, timeout: float = 15.0) -> bytes:
    """A screenshot once two in a row agree (WebGL has finished drawing), notices closed."""
    import io

    from PIL import Image

    def arr(png: bytes) -> np.ndarray:
        return np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), np.int16)

    prev = page.screenshot()
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        time.sleep(0.6)
        cur = page.screenshot()
        if (np.abs(arr(cur) - arr(prev)).sum(-1) > 30).mean() < 1e-4:
            return cur
        prev = cur
    return prev


def _scroll_to(page: Any, text: str) -> None:
    """Scroll the control panel so that the visible element with ``text`` is at its top."""
    page.get_by_text(text).locator("visible=true").first.evaluate("e => e.scrollIntoView({block: 'start'})")
    time.sleep(0.5)


def take(app: Any, out: Path, step: int | None = None, width: int = 1600, height: int = 1100) -> list[Path]:
    """Drive ``app`` (a :class:`~acevis.viewer.app.ViewerApp` with an episode, and an evaluation
    when ``viewer_eval.png`` is wanted) through the README views and write them under ``out``;
    returns the files written."""
    from acevis.viewer.headless import (
        chromium_page,
        click,
        dismiss_notifications,
        open_tab,
        text_box,
        wait_until,
    )

    ep = app.episode
    if ep is None or not ep.steps:
        raise SystemExit("screenshots: the app has no episode to show")
    planned = [s.step for s in ep.steps if s.candidates]
    i = step if step is not None else (planned[0] if planned else 0)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []

    def shot(name: str) -> None:
        written.append(out / name)
        written[-1].write_bytes(_settle(page))

    with chromium_page(app.url, width, height) as page:
        if not app.wait_for_client(60):
            raise SystemExit("screenshots: the browser did not connect")
        page.get_by_text(ep.label).first.wait_for(timeout=60000)
        dismiss_notifications(page)
        app.frame(ep)

        app.set_step(i)
        rec = app.record
        if rec.chosen is not None:
            app.select_candidate(rec.chosen)
        open_tab(page, "Views")
        shot("viewer_replay.png")

        open_tab(page, "Imagine")
        if rec.candidates:
            # query a view the policy did not choose, to show that any view can be asked about
            k = int(np.argsort([cv.score for cv in rec.candidates])[len(rec.candidates) // 2])
            app.imagine.set_query(rec.candidates[k].T_world_cam)
        app.imagine.last_query = None
        click(page.get_by_role("button", name="imagine", exact=True))
        wait_until(lambda: app.imagine.last_query is not None, 60)
        click(page.get_by_role("button", name="score all candidates"))
        wait_until(lambda: app.imagine.last_rescore is not None, 300)
        time.sleep(1.0)
        _scroll_to(page, "imagined depth (query)")
        shot("viewer_imagine.png")
        if app.imagine.last_rescore is not None and app.imagine.last_rescore.rows:
            _scroll_to(page, "score all candidates")
            shot("viewer_rescore.png")

        app.set_step(ep.n_steps - 1)
        open_tab(page, "Plot")
        shot("viewer_episode.png")

        if app.evaluation is not None:
            open_tab(page, "Evaluation")
            box = text_box(page)
            box.fill("ace-nbv failures")
            box.press("Enter")
            page.get_by_text("episodes match").locator("visible=true").first.wait_for(timeout=60000)
            time.sleep(1.0)
            _scroll_to(page, "filter")
            shot("viewer_eval.png")
    return written


def take_dashboard(app: Any, out: Path, width: int = 1600, height: int = 1000) -> Path:
    """``out/viewer_dashboard.png``: what ``acevis view EVAL_DIR`` opens on (``app`` holds only the
    evaluation folder): the result charts left of the 3D view, the Evaluation tab beside them."""
    from acevis.viewer.headless import chromium_page, dismiss_notifications

    out.mkdir(parents=True, exist_ok=True)
    path = out / "viewer_dashboard.png"
    with chromium_page(app.url, width, height) as page:
        if not app.wait_for_client(60):
            raise SystemExit("screenshots: the browser did not connect")
        page.locator(".js-plotly-plot").nth(3).wait_for(timeout=180000)  # the fourth chart drawn
        dismiss_notifications(page)
        path.write_bytes(_settle(page))
    return path


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m acevis.viewer.screenshots", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("paths", nargs="*", help="recordings (default: the bundled sample)")
    p.add_argument("--out", default="docs/images", help="folder for the PNGs (default docs/images)")
    p.add_argument("--step", type=int, default=None, help="step for the replay shot (default: the first that plans)")
    p.add_argument("--checkpoint", default=None, help="ACE-NBV checkpoint for the imagine shot (default: the shipped one)")
    p.add_argument("--eval", default="docs/results/table1", help="an evaluation folder for viewer_eval.png "
                   "(default docs/results/table1; '' for none)")
    p.add_argument("--width", type=int, default=1600)
    p.add_argument("--height", type=int, default=1100)
    args = p.parse_args(argv)

    from acevis.viewer.app import ViewerApp
    from acevis.viewer.episodes import RecordingError, open_path
    from acevis.viewer.evaluation import EvalFolder, is_eval_folder
    from acevis.viewer.paths import resolve_paths
    from acevis.viewer.scoring import default_scorers

    paths, note = resolve_paths(args.paths)
    if not paths:
        print(f"screenshots: {note}", file=sys.stderr)
        return 2
    try:
        episodes = [open_path(x) for x in paths]
    except RecordingError as e:
        print(f"screenshots: {e}", file=sys.stderr)
        return 2
    scorers, notes = default_scorers(args.checkpoint)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    evaluation = EvalFolder(args.eval) if args.eval and is_eval_folder(args.eval) else None
    app = ViewerApp(episodes, port=0, scorers=scorers, notes=notes, evaluation=evaluation)
    try:
        files = take(app, Path(args.out), args.step, args.width, args.height)
    finally:
        app.close()
    if evaluation is not None:
        board = ViewerApp([], port=0, evaluation=EvalFolder(args.eval))  # as `acevis view EVAL_DIR` opens
        try:
            files.append(take_dashboard(board, Path(args.out), args.width, 1000))
        finally:
            board.close()
    for f in files:
        print(f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
