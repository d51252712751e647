"""Logging cost: Rerun and MCAP sinks per step (direct and on their threads), vs a typical loop step;
bytes per step of each file and write throughput.

Scene: a 4 cm sphere on a table (analytic depth with the simulator's default noise model, no
simulator), 640x480 depth, 40^3 TSDF.
The typical step is breyer-ig's own step on that scene (loop timings, no sink). With
``make_sinks`` (threaded) the loop only enqueues; the writers run on their own threads. The records
logged are those steps, with 100 grasps and 40x30 imagined depth and quality maps on each of the
16 candidates (what ACE-NBV logs).
"""

from __future__ import annotations

import dataclasses
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from acevis.bench import BenchOptions, BenchResult
from acevis.core.analytic import render_spheres
from acevis.core.geometry import Bbox, CameraIntrinsics, look_at
from acevis.core.grasp import Grasp, GraspSet, rotation_from_view_angle
from acevis.core.protocols import ExecutionResult, ResolvedViews, Sink
from acevis.core.records import EpisodeSetup, GraspOutcome, Observation, StepRecord

AREA = "record"
_CENTER = np.array([0.5, 0.0, 0.04])
_RADIUS = 0.04


def _render(intr: CameraIntrinsics, T: np.ndarray) -> np.ndarray:
    """Exact depth (H, W) float32 of the sphere above the table z = 0."""
    return render_spheres(intr, T, _CENTER[None], np.array([_RADIUS]))


class _SphereSource:
    name = "bench-sphere"

    def __init__(self, intr: CameraIntrinsics) -> None:
        self.intr = intr
        self.t = 0.0
        self.rng = np.random.default_rng(0)

    def reset(self, seed: int) -> EpisodeSetup:
        return EpisodeSetup(Bbox.from_arrays(_CENTER - _RADIUS, _CENTER + _RADIUS),
                            look_at([0.2, 0.0, 0.35], _CENTER), self.intr, seed)

    def resolve_views(self, T: np.ndarray) -> ResolvedViews:
        T = np.asarray(T).reshape(-1, 4, 4)
        return ResolvedViews(T.copy(), np.ones(len(T), bool))

    def recorded_views(self) -> None:
        return None

    def observe(self, T: np.ndarray) -> Observation:
        """Exact depth plus the simulator's default noise model (so files compress as real ones)."""
        self.t += 0.5
        d = _render(self.intr, T).astype(np.float64)
        noisy = d + self.rng.normal(size=d.shape) * (0.0005 + 0.0025 * d**2)
        noisy[(d == 0) | (self.rng.uniform(size=d.shape) < 0.005)] = 0.0
        return Observation(noisy.astype(np.float32), self.intr, np.asarray(T, float), self.t)

    def execute(self, grasp: Grasp) -> ExecutionResult:
        return ExecutionResult(GraspOutcome.SUCCESS, {})

    def close(self) -> None:
        pass


def _enrich(rec: StepRecord, rng: np.random.Generator) -> StepRecord:
    """The record with 100 grasps and 40x30 imagined depth/quality maps on every candidate."""
    n = 100
    v = rng.normal(size=(n, 3)) * 0.3 + [0, 0, -1.0]
    g = GraspSet(_CENTER + rng.normal(scale=0.01, size=(n, 3)), rotation_from_view_angle(v, rng.uniform(-3, 3, n)),
                 rng.uniform(0.01, 0.08, n), rng.uniform(0, 1, n))
    small = rec.observation.intrinsics.scaled(40, 30)
    cands = []
    for c in rec.candidates:
        im = _render(small, c.T_world_cam)
        q = rng.uniform(0, 1, im.shape).astype(np.float32)
        q[im == 0] = np.nan
        cands.append(dataclasses.replace(c, imagined_depth=im, quality_map=q))
    return dataclasses.replace(rec, grasps=g, best_grasp=g.best_index(), candidates=cands)


def _median_ms(xs: list[float]) -> float:
    return 1e3 * statistics.median(xs) if xs else float("nan")


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.core.protocols import ListSink
    from acevis.record.mcap_sink import McapSink
    from acevis.record.rerun_sink import RerunSink
    from acevis.record.sinks import make_sinks

    out: list[BenchResult] = []
    n_steps = 3 if opts.quick else 5
    intr = CameraIntrinsics.from_fov(640, 480, 42.5)
    cfg = LoopConfig(t_max=n_steps, q_max=2.0, device=opts.device)  # never stops early

    # 1. the typical step (after a warm-up episode), and the loop's records
    run_episode(_SphereSource(intr), make_policy("breyer-ig"), 0, None, dataclasses.replace(cfg, t_max=1))
    keep = ListSink()
    res = run_episode(_SphereSource(intr), make_policy("breyer-ig"), 0, keep, cfg)
    step_s = [s.timings["step"] for s in res.steps]
    typical_ms = _median_ms(step_s)
    out.append(BenchResult(AREA, "typical loop step, no sink (breyer-ig, 640x480)", typical_ms, "ms",
                           f"median of {len(step_s)} steps"))
    rng = np.random.default_rng(0)
    planned = [r for r in res.steps if r.candidates] or res.steps
    n_rec = 8 if opts.quick else 20
    records = [dataclasses.replace(_enrich(planned[k % len(planned)], rng), step=k) for k in range(n_rec)]
    start, end = res.start, res.end

    # 2. each sink on the loop's thread (unthreaded): ms per step, bytes per step, MB/s
    with tempfile.TemporaryDirectory() as tmp:
        makers: tuple[tuple[str, Callable[[Path], list[Sink]]], ...] = (
            ("mcap", lambda d: [McapSink(d / "episode.mcap")]),
            ("rerun", lambda d: [RerunSink(d / "episode.rrd")]),
            ("rerun without candidate maps", lambda d: [RerunSink(d / "episode.rrd", candidate_images=False)]),
            ("both", lambda d: [RerunSink(d / "episode.rrd"), McapSink(d / "episode.mcap")]))
        for label, make in makers:
            d = Path(tmp) / label
            sinks = make(d)
            for s in sinks:
                s.start(start)
            size0 = sum(f.stat().st_size for f in d.glob("episode.*"))
            times = []
            cpu0 = time.process_time()
            for r in records:
                t = time.perf_counter()
                for s in sinks:
                    s.step(r)
                times.append(time.perf_counter() - t)
            cpu_ms = 1e3 * (time.process_time() - cpu0) / len(records)
            size1 = sum(f.stat().st_size for f in d.glob("episode.*"))
            t = time.perf_counter()
            for s in sinks:
                s.end(end)
                s.close()
            close_ms = 1e3 * (time.perf_counter() - t)
            ms = _median_ms(times)
            per_step = (size1 - size0) / len(records)
            out.append(BenchResult(AREA, f"{label}: step() on the loop thread", ms, "ms",
                                   f"{100 * ms / typical_ms:.1f} % of a typical step (wall, median)"))
            out.append(BenchResult(AREA, f"{label}: CPU time per step", cpu_ms, "ms",
                                   "all threads of the process (robust to a busy machine)"))
            if label == "rerun without candidate maps":
                with_maps = next(r.value for r in out if r.name == "rerun: bytes per step")
                n_cand = max(1, len(records[0].candidates))
                out.append(BenchResult(AREA, "rerun: candidate maps per candidate per step",
                                       (with_maps - per_step / 1e6) * 1e3 / n_cand, "KB",
                                       f"{n_cand} candidates with 40x30 imagined depth and quality maps (random "
                                       "qualities: an upper bound); RerunSink(candidate_images=False) leaves them "
                                       "to the .mcap"))
            if label != "both":
                out.append(BenchResult(AREA, f"{label}: bytes per step", per_step / 1e6, "MB",
                                       f"file {sum(f.stat().st_size for f in d.glob('episode.*')) / 1e6:.2f} MB for "
                                       f"{len(records)} steps"))
                out.append(BenchResult(AREA, f"{label}: write throughput", per_step / 1e6 / (ms / 1e3), "MB/s",
                                       "bytes per step / step() time"))
            out.append(BenchResult(AREA, f"{label}: end() + close()", close_ms, "ms"))

        # 3. both sinks on their threads (make_sinks): cost seen by the loop, and the drain at close
        threaded = make_sinks(Path(tmp) / "threaded")
        threaded.start(start)
        times = []
        t_all = time.perf_counter()
        for r in records:
            t = time.perf_counter()
            threaded.step(r)
            times.append(time.perf_counter() - t)
        threaded.end(end)
        t = time.perf_counter()
        threaded.close()
        drain = time.perf_counter() - t
        ms = _median_ms(times)
        out.append(BenchResult(AREA, "both, threaded (make_sinks): step() on the loop thread", ms, "ms",
                               f"{100 * ms / typical_ms:.2f} % of a typical step"))
        out.append(BenchResult(AREA, "both, threaded: wait for the writers at close", 1e3 * drain, "ms",
                               f"{len(records)} steps queued at once in "
                               f"{1e3 * (time.perf_counter() - t_all - drain):.0f} ms; in the loop the writers "
                               "keep up between steps"))

    return out
