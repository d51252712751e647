"""Viewer latency: "imagine" click to result in headless Chromium (:mod:`acevis.bench.viewer_browser`:
warm and first-click, split into page, websocket, server and paint), the server's own costs
(step changes, imagine, score all candidates, the policy replay behind re-scoring), and loading a
10-step recording.

The recording is a 10-view SAPIEN episode (breyer-ig with the stop rule off, 640x480 depth)
written with the real McapSink into a temporary folder, or ``opts.extra["recording"]`` (or the
environment variable ``ACEVIS_BENCH_VIEWER_RECORDING``) when given. The model is the shipped
checkpoint when it loads, else the same network with random weights (same cost; the note says
which). The machine's state is reported with the numbers: the 1-minute load average, the CPU
model and the fp32 matmul GFLOP/s of the same run (compare ratios across machines, not times).
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from acevis.bench import BenchOptions, BenchResult

AREA = "viewer"


def _recording(tmp: Path, n_steps: int) -> Path:
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.record.mcap_sink import McapSink
    from acevis.sim import SimSource
    from acevis.sim.config import SimConfig

    path = tmp / "episode.mcap"
    source = SimSource(SimConfig())
    sink = McapSink(path)
    try:
        run_episode(source, make_policy("breyer-ig", min_gain=0.0), 0, sink,
                    LoopConfig(t_max=n_steps, q_max=1.01, execute=False))
    finally:
        sink.close()
        source.close()
    return path


def _scorer() -> tuple[Any, str]:
    from acevis.viewer.scoring import ModelScorer, ScorerUnavailable

    try:
        return ModelScorer(), "shipped checkpoint"
    except ScorerUnavailable:
        import torch

        from acevis.core.model.config import ModelConfig
        from acevis.core.model.network import ACENBVModel

        torch.manual_seed(0)
        return ModelScorer(model=ACENBVModel(ModelConfig()).eval()), "no checkpoint: random weights, same cost"


def run(opts: BenchOptions) -> list[BenchResult]:
    import os

    from acevis.bench.model import _matmul_gflops
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.episodes import load_recording

    out: list[BenchResult] = [BenchResult(AREA, "machine load average at start (1 min)", os.getloadavg()[0], "",
                                          f"{os.cpu_count()} cores ({_cpu_model()}): numbers scale with contention"),
                              BenchResult(AREA, "fp32 1024^2 matmul, this run", _matmul_gflops(3), "GFLOP/s",
                                          "torch's default threads: the machine's speed right now")]
    n_steps = 10
    with tempfile.TemporaryDirectory(prefix="acevis-bench-viewer-") as tmp:
        given = opts.extra.get("recording") or os.environ.get("ACEVIS_BENCH_VIEWER_RECORDING")
        t0 = time.perf_counter()
        path = Path(given) if given else _recording(Path(tmp), n_steps)
        if not given:
            out.append(BenchResult(AREA, f"write a {n_steps}-step sim recording (setup)", time.perf_counter() - t0, "s"))
        reps = 1 if opts.quick else 3
        loads = []
        for _ in range(reps):
            t = time.perf_counter()
            ep = load_recording(path)
            loads.append(time.perf_counter() - t)
        size = path.stat().st_size / 2**20
        out.append(BenchResult(AREA, f"load a {ep.n_steps}-step recording (decode)", statistics.median(loads), "s",
                               f"{size:.1f} MiB MCAP"))
        scorer, which = _scorer()
        t = time.perf_counter()
        app = ViewerApp([ep], port=0, scorers=[scorer], warm_up=False)
        out.append(BenchResult(AREA, "open the app on it (server + first step drawn)", time.perf_counter() - t, "s"))
        try:
            cold, warm = [], []
            for i in range(ep.n_steps):
                t = time.perf_counter()
                app.set_step(i)
                cold.append(time.perf_counter() - t)
            for i in range(ep.n_steps):
                t = time.perf_counter()
                app.set_step(i)
                warm.append(time.perf_counter() - t)
            out.append(BenchResult(AREA, "step change, first visit (mesh, cloud computed)", 1e3 * float(np.median(cold)),
                                   "ms", "median over steps"))
            out.append(BenchResult(AREA, "step change, revisit (cached)", 1e3 * float(np.median(warm)), "ms"))
            out.extend(_imagine_server(app, ep, which, reps))
            from acevis.bench.viewer_browser import imagine_in_browser

            out.extend(imagine_in_browser(app, which, 3 if opts.quick else 8))
            out.append(BenchResult(AREA, "machine load average at the end (1 min)", os.getloadavg()[0], ""))
        finally:
            app.close()
    return out


def _imagine_server(app: Any, ep: Any, which: str, reps: int) -> list[BenchResult]:
    """What the "imagine" callback costs on the server: the panel's own code path, timed over
    several steps; a fresh cache key each time makes it encode the TSDF like a first click."""
    panel = app.imagine
    scorer = panel.scorers[0]
    warm, app.background.warm = app.background.warm, False  # no background encode racing these timings
    new, again = [], []
    stages: list[dict[str, float]] = []
    for r in range(3 * reps):
        i = r % ep.n_steps
        app.set_step(i)
        rec = ep.steps[i]
        scorer._features.clear()  # forget encoded steps: the click pays the encoder
        t = time.perf_counter()
        panel.imagine()
        new.append(time.perf_counter() - t)
        t = time.perf_counter()
        panel.imagine()
        again.append(time.perf_counter() - t)
        if panel.last_query is not None:
            stages.append(dict(panel.last_query.timings))
    rec = ep.steps[ep.n_steps // 2]
    poses = np.stack([c.T_world_cam for c in rec.candidates]) if rec.candidates else rec.observation.T_world_cam[None]
    t = time.perf_counter()
    scorer.score(("bench", "all"), rec, ep.start.setup.target_bbox, poses, images=False)
    all_views = time.perf_counter() - t
    planned = [s.step for s in ep.steps if s.candidates]
    app.set_step(planned[min(2, len(planned) - 1)] if planned else 0)
    t = time.perf_counter()
    res = panel.score_candidates()  # what "score all candidates" runs (the policy replay, if it needs one)
    rescore_s = time.perf_counter() - t
    app.background.warm = warm
    rescore_note = (f"{ep.start.policy} recording, step {app.state.step}: {res.method}; "
                    f"max |re-scored - recorded| {res.max_abs_difference:.3g}") if res is not None and res.rows else "no candidates"

    parts = {k: 1e3 * statistics.median(st.get(k, 0.0) for st in stages)
             for k in ("grasps", "quality_maps", "depth")} if stages else {}

    def stats(x: list[float]) -> str:
        return f"p90 {1e3 * float(np.percentile(x, 90)):.0f} ms over {len(x)}; {which}"

    return [
        BenchResult(AREA, "imagine one view, first on a step (encode + decode + images)",
                    1e3 * statistics.median(new), "ms", stats(new)),
        BenchResult(AREA, "imagine one view, again on that step (decode + images)",
                    1e3 * statistics.median(again), "ms", stats(again)),
        BenchResult(AREA, "  where that goes (model stages, median)", sum(parts.values()) if parts else float("nan"),
                    "ms", ", ".join(f"{k} {v:.0f} ms" for k, v in parts.items()) or "no result"),
        BenchResult(AREA, f"model scores of all {len(poses)} candidates of a step (one batch, no maps)", 1e3 * all_views,
                    "ms", f"TSDF encoded; {which}"),
        BenchResult(AREA, "score all candidates (the button: re-scored + other scorers)", rescore_s, "s", rescore_note),
    ]


def _cpu_model() -> str:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"
