"""Benchmark of the ACE-NBV model's imagination (``acevis bench --only model``).

The NBV step of the paper: 16 candidate views x 512 grasp centres from one encoded TSDF, batched
(one call for all views) vs one view at a time, without depth maps and with 40x30 imagined depth
maps per view; the encoder once per step; the achieved GFLOP/s of the batched call (dense-layer
multiply-adds x 2 plus bilinear sampling, :func:`acevis.core.model.model_flops`) next to torch's
fp32 matmul GFLOP/s measured in the same run, at 1 thread and at torch's default thread count.
The model runs in the precision every consumer resolves (``$ACEVIS_PRECISION``, else auto: bf16 on
a CPU with native bf16, :mod:`acevis.core.model.precision`); the same call in the other precision
is reported beside it.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable

import numpy as np
import torch

from acevis.bench import (
    CPU_CLOCK,
    BenchOptions,
    BenchResult,
    interleaved,
    time_samples,
    torch_code,
    torch_threads,
)


def _times(fn, repeat: int, warmup: int = 1, clock: Callable[[], float] = time.perf_counter) -> tuple[float, float]:
    """(median, best) time of ``fn()`` in seconds by ``clock``. On a shared machine the best run is
    the closest to the call's own cost; both are reported."""
    ts = time_samples(fn, repeat, warmup, clock)
    return statistics.median(ts), min(ts)


def _scene():
    from acevis.core.geometry import Bbox, CameraIntrinsics, look_at, task_frame_for_bbox
    from acevis.core.tsdf import TSDFVolume

    rng = np.random.default_rng(0)
    centres = np.c_[0.45 + rng.uniform(-0.08, 0.08, (5, 2)), np.zeros(5)]
    radii = rng.uniform(0.02, 0.04, 5)
    centres[:, 2] = radii
    bbox = Bbox.from_arrays(centres[0] - radii[0], centres[0] + radii[0])
    intr = CameraIntrinsics.from_fov(640, 480, 42.5)
    from acevis.core.analytic import render_spheres

    vol = TSDFVolume(task_frame_for_bbox(bbox))
    small = intr.scaled(160, 120)
    for eye in ([0.2, 0.0, 0.4], [0.45, 0.3, 0.4]):
        T = look_at(eye, centres[0])
        vol.integrate(render_spheres(small, T, centres, radii), small, T)
    return bbox, intr, vol


def _matmul_gflops(repeat: int, dtype: torch.dtype = torch.float32, clock: Callable[[], float] = time.perf_counter) -> float:
    n = 1024
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    _, best = _times(lambda: a @ b, repeat=repeat, warmup=2, clock=clock)
    return 2 * n**3 / best / 1e9


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.core.imagine import encode_volume, imagine
    from acevis.core.model import ACENBVModel, load_model, model_flops
    from acevis.core.model.checkpoint import CheckpointError
    from acevis.core.views import breyer_candidate_views

    try:
        model = load_model(device=opts.device)
        which = "shipped checkpoint"
    except CheckpointError:
        torch.manual_seed(0)
        model = ACENBVModel().to(opts.device).eval()
        which = "random weights (no checkpoint)"
    cfg = model.cfg
    bbox, intr, vol = _scene()
    views = breyer_candidate_views(bbox)  # 16
    K, N = len(views), 512
    centres = bbox.lo + np.random.default_rng(1).uniform(0, 1, (N, 3)) * bbox.size
    rep = 3 if opts.quick else 15
    out: list[BenchResult] = []
    default_threads = torch.get_num_threads()
    from acevis.core.model.precision import DTYPES, native_bf16, set_inference_precision

    precision = set_inference_precision(model)  # what every consumer runs: $ACEVIS_PRECISION, else auto
    for threads in sorted({1, default_threads}):
        with torch_threads(threads):
            tag = f"{threads} thread{'s, wall time' if threads > 1 else ', CPU time'}"
            clk = CPU_CLOCK if threads == 1 else time.perf_counter
            with torch.no_grad():
                feats = encode_volume(model, vol)
                t_enc, b_enc = _times(lambda: encode_volume(model, vol), repeat=rep, clock=clk)

                def batched(depth, feats=feats):
                    feats.sdf_grid = None  # the depth grid is decoded anew every step, count it
                    return imagine(model, feats, bbox, views, intr, depth_hw=(30, 40) if depth else None, centres=centres)

                def per_view(depth, feats=feats):
                    feats.sdf_grid = None
                    for k in range(K):
                        if depth:
                            feats.sdf_grid = None
                        imagine(model, feats, bbox, views[k : k + 1], intr, depth_hw=(30, 40) if depth else None,
                                centres=centres)

                from acevis.core.ckernel import kernels

                # each figure in turns with the same call on the torch code (ACEVIS_CKERNEL=0, the code
                # before the C kernels): both see the same load
                s0, s0t, s1, s1t = interleaved([lambda: batched(False), torch_code(lambda: batched(False)),
                                                lambda: batched(True), torch_code(lambda: batched(True))],
                                               repeat=rep, clock=clk)
                t_b0, b_b0, b_t0 = statistics.median(s0), min(s0), min(s0t)
                t_b1, b_b1, b_t1 = statistics.median(s1), min(s1), min(s1t)
                how = "C kernels" if kernels() is not None else "no C compiler: torch"
                t_v0, b_v0 = _times(lambda: per_view(False), repeat=max(2, rep // 3), clock=clk)
                t_v1, b_v1 = _times(lambda: per_view(True), repeat=max(2, rep // 3), clock=clk)
            mm = _matmul_gflops(rep * 2, clock=clk)
            mm_p = _matmul_gflops(rep * 2, DTYPES[precision], clk) if precision != "fp32" else mm
            n_rays = K * 30 * 40
            samples = cfg.n_uniform_infer + cfg.n_up_steps_infer * cfg.n_importance_infer
            fl0 = model_flops(cfg, K * N)
            G = cfg.resolution
            fl1 = fl0 + model_flops(cfg, 0, n_depth_points=G**3) + n_rays * samples * 16.0  # grid decode + trilinear
            g0, g1 = fl0 / b_b0 / 1e9, fl1 / b_b1 / 1e9
            med = "median {:.1f} ms over {} runs"
            pt = f"{precision}, {tag}"
            at_mm = f"at the {precision} matmul rate"
            out += [
                BenchResult("model", f"encode TSDF once per step ({tag}), best", b_enc * 1e3, "ms", f"{which}; " + med.format(t_enc * 1e3, rep)),
                BenchResult("model", f"imagine 16 views x 512 centres, batched, no depth ({pt}), best", b_b0 * 1e3, "ms",
                            f"{fl0 / 1e9:.2f} GFLOP; target <= 1/0.75 of the limit; " + med.format(t_b0 * 1e3, rep),
                            limit=fl0 / (mm_p * 1e9) * 1e3, limit_label=at_mm),
                BenchResult("model", f"  same, the torch code without the C kernels ({pt}), best", b_t0 * 1e3, "ms",
                            "ACEVIS_CKERNEL=0, in turns with the kernels' runs", limit=b_b0 * 1e3, limit_label=how),
                BenchResult("model", f"  same, one view at a time ({pt}), best", b_v0 * 1e3, "ms",
                            f"batched {b_v0 / b_b0:.1f}x faster; " + med.format(t_v0 * 1e3, max(2, rep // 3)),
                            limit=b_b0 * 1e3, limit_label="batched, same run"),
                BenchResult("model", f"imagine + 40x30 depth per view, batched ({pt}), best", b_b1 * 1e3, "ms",
                            f"{fl1 / 1e9:.2f} GFLOP; target <= 1/0.6 of the limit; " + med.format(t_b1 * 1e3, rep),
                            limit=fl1 / (mm_p * 1e9) * 1e3, limit_label=at_mm),
                BenchResult("model", f"  same, the torch code without the C kernels ({pt}), best", b_t1 * 1e3, "ms",
                            "ACEVIS_CKERNEL=0, in turns with the kernels' runs", limit=b_b1 * 1e3, limit_label=how),
                BenchResult("model", f"  same, one view at a time ({pt}), best", b_v1 * 1e3, "ms",
                            f"batched {b_v1 / b_b1:.1f}x faster; " + med.format(t_v1 * 1e3, max(2, rep // 3)),
                            limit=b_b1 * 1e3, limit_label="batched, same run"),
                BenchResult("model", "GFLOP per batched call, no depth", fl0 / 1e9, "GFLOP", f"with depth {fl1 / 1e9:.2f}"),
                BenchResult("model", f"achieved GFLOP/s, batched no depth ({pt})", g0, "GFLOP/s",
                            f"{100 * g0 / mm_p:.0f} % of {precision} matmul (target >= 75 %), best run",
                            limit=mm_p, limit_label=f"{precision} matmul, same run"),
                BenchResult("model", f"achieved GFLOP/s, batched with depth ({pt})", g1, "GFLOP/s",
                            f"{100 * g1 / mm_p:.0f} % of {precision} matmul (target >= 60 %)",
                            limit=mm_p, limit_label=f"{precision} matmul, same run"),
                BenchResult("model", f"torch fp32 matmul 1024^2 ({tag}), best", mm, "GFLOP/s", "same run"),
            ]
            if precision != "fp32":
                out.append(BenchResult("model", f"torch {precision} matmul 1024^2 ({tag}), best", mm_p, "GFLOP/s",
                                       f"same run; {mm_p / mm:.1f}x fp32"))
            other = "fp32" if precision == "bf16" else ("bf16" if native_bf16() else "")
            if other:  # the same call in the other precision (ACEVIS_PRECISION chooses)
                with torch.no_grad():
                    set_inference_precision(model, other)
                    t_o, b_o = _times(lambda: batched(False), repeat=rep, clock=clk)
                    set_inference_precision(model, precision)
                mm_o = mm if other == "fp32" else _matmul_gflops(rep * 2, DTYPES[other], clk)
                out.append(BenchResult("model", f"  no depth in {other} instead ({tag}), best", b_o * 1e3, "ms",
                                       f"{fl0 / b_o / 1e9 / mm_o * 100:.0f} % of {other} matmul; {b_o / b_b0:.2f}x the "
                                       f"{precision} call; " + med.format(t_o * 1e3, rep)))
    return out
