"""Batch-evaluation throughput: episodes per hour with 1 and 2 worker processes on the SAPIEN
scene, their ratio (target >= 1.8x on 2 cores), and the cost of ``--log all`` vs ``--log none``.

Throughput is reported two ways: *wall* (episodes / wall time of the whole ``evaluate`` call,
worker start-up included) and *steady* (each worker's first episode dropped, the rest divided by
the time the worker spent on them, summed over workers: what a long evaluation sustains).
Options (``BenchOptions.extra``): ``policies`` (default ``top-view,breyer-ig``), ``episodes`` per
policy and configuration (default 6, quick 2).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from acevis.bench import BenchOptions, BenchResult


def _steady_eph(rows: list[dict[str, Any]]) -> float:
    by: dict[str, list[float]] = {}
    for r in rows:  # rows arrive in completion order per worker
        by.setdefault(str(r["worker"]), []).append(float(r["wall_time"]))
    rate = 0.0
    for times in by.values():
        rest = times[1:]
        if rest and sum(rest) > 0:
            rate += len(rest) / sum(rest)
    return 3600.0 * rate


def _run(policies: list[str], episodes: int, workers: int, log: str, seed_base: int, out: Path,
         device: str) -> tuple[float, float, list[dict[str, Any]]]:
    from acevis.config import config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.eval import EvalConfig, evaluate
    from acevis.sim.config import SimConfig

    cfg = EvalConfig(policies=policies, episodes=episodes, workers=workers, log=log, seed_base=seed_base,
                     loop=LoopConfig(device=device), source="sim", source_config=config_to_dict(SimConfig()))
    t0 = time.perf_counter()
    res = evaluate(cfg, out, progress=False, report=False)
    wall = time.perf_counter() - t0
    n = len(res.new_rows)
    return 3600.0 * n / wall, _steady_eph(res.new_rows), res.new_rows


def run(opts: BenchOptions) -> list[BenchResult]:
    policies = opts.extra.get("policies", "top-view,breyer-ig").split(",")
    episodes = int(opts.extra.get("episodes", 2 if opts.quick else 6))
    note = f"{','.join(policies)}, {episodes} ep/policy, 640x480, load {os.getloadavg()[0]:.1f}"
    out: list[BenchResult] = []
    with tempfile.TemporaryDirectory(prefix="acevis-bench-eval-") as tmp:
        root = Path(tmp)
        w1, s1, _ = _run(policies, episodes, 1, "none", 200_000, root / "w1", opts.device)
        w2, s2, _ = _run(policies, episodes, 2, "none", 200_000, root / "w2", opts.device)
        out += [
            BenchResult("eval", "episodes/hour, 1 worker (wall)", w1, "ep/h", note),
            BenchResult("eval", "episodes/hour, 2 workers (wall)", w2, "ep/h", note),
            BenchResult("eval", "2 vs 1 workers (wall)", w2 / w1, "x", "target >= 1.8"),
            BenchResult("eval", "episodes/hour, 1 worker (steady)", s1, "ep/h", "first episode per worker dropped"),
            BenchResult("eval", "episodes/hour, 2 workers (steady)", s2, "ep/h", "first episode per worker dropped"),
            BenchResult("eval", "2 vs 1 workers (steady)", s2 / s1 if s1 else float("nan"), "x", "target >= 1.8"),
        ]
        # logging: the same episodes with and without recordings, 2 workers as an evaluation runs
        wa, sa, rows = _run(policies, episodes, 2, "all", 200_000, root / "all", opts.device)
        size = sum(f.stat().st_size for f in (root / "all" / "episodes").rglob("*") if f.is_file())
        out += [
            BenchResult("eval", "episodes/hour, 2 workers, --log all (wall)", wa, "ep/h", note),
            BenchResult("eval", "--log all slowdown vs none (wall)", 100.0 * (w2 / wa - 1.0), "%", "target <= 10 %"),
            BenchResult("eval", "--log all slowdown vs none (steady)", 100.0 * (s2 / sa - 1.0) if sa else float("nan"),
                        "%", "target <= 10 %"),
            BenchResult("eval", "recording size per episode", size / max(1, len(rows)) / 1e6, "MB", ".rrd + .mcap"),
        ]
    return out
