"""Episode wall time on the SAPIEN scene, per policy, with the time spent in each stage."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from acevis.bench import BenchOptions, BenchResult


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.sim import SimSource
    from acevis.sim.config import SimConfig

    seeds = [0] if opts.quick else [0, 1, 2]
    # (label, policy, parameters): breyer-ig also as acevis eval runs it (no logged depth images),
    # the decision active_grasp makes at 4 Hz (250 ms)
    policies = [("top-view", "top-view", {}), ("breyer-ig", "breyer-ig", {}),
                ("breyer-ig (eval: no depth images)", "breyer-ig", {"render_depth": False})]
    # the decision rows must plan: a grasp good enough at the first view would end the episode
    # before any decision, so the last row never stops on quality and takes 3 views
    decision: dict[str, dict[str, Any]] = {"breyer-ig (eval: no depth images)": {"q_max": 1.0, "t_max": 3}}
    out: list[BenchResult] = []
    t0 = time.perf_counter()
    source = SimSource(SimConfig())
    out.append(BenchResult("loop", "source start-up (SAPIEN world, first render)", time.perf_counter() - t0, "s"))
    try:
        for label, name, params in policies:
            walls: list[float] = []
            views: list[int] = []
            stages: dict[str, list[float]] = {}
            for seed in seeds:
                policy = make_policy(name, **params)
                t = time.perf_counter()
                res = run_episode(source, policy, seed, config=LoopConfig(device=opts.device, **decision.get(label, {})))
                walls.append(time.perf_counter() - t)
                views.append(res.end.n_views)
                for step in res.steps:
                    for k, v in step.timings.items():
                        stages.setdefault(k, []).append(v)
            out.append(BenchResult("loop", f"{label}: episode wall time", float(np.mean(walls)), "s",
                                   f"{len(seeds)} seeds, mean {np.mean(views):.1f} views"))
            for k in ("observe", "integrate", "detect", "plan"):
                if k in stages:
                    four_hz = k == "plan" and name == "breyer-ig"
                    out.append(BenchResult("loop", f"{label}: {k} per step", 1e3 * float(np.median(stages[k])), "ms",
                                           "median over steps", limit=250.0 if four_hz else None,
                                           limit_label="active_grasp plans at 4 Hz" if four_hz else ""))
    finally:
        source.close()
    return out
