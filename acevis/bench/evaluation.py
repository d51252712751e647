"""Batch-evaluation throughput: episodes per hour with 1 and 2 worker processes on the SAPIEN
scene, their ratio (target >= 1.8x on 2 cores), and the cost of ``--log all`` vs ``--log none``.

Throughput is reported two ways: *wall* (episodes / wall time of the whole ``evaluate`` call,
worker start-up included) and *steady* (each worker's first episode dropped, the rest divided by
the time the worker spent on them, summed over workers: what a long evaluation sustains). The
logging overhead is also given in worker CPU seconds per episode (recording threads included),
which other processes on the machine disturb less than wall time.
Options (``BenchOptions.extra``): ``policies`` (default ``top-view,breyer-ig``), ``episodes`` per
policy and configuration (default 6, quick 2).
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acevis.eval.spec import LogFormat, LogMode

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


def _autogroup() -> bool:
    try:
        return Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip() == "1"
    except OSError:
        return False


def _others() -> float:
    return os.getloadavg()[0]


def _steady_cpu(rows: list[dict[str, Any]]) -> float:
    """Mean worker CPU seconds per episode, each worker's first episode dropped."""
    by: dict[str, list[float]] = {}
    for r in rows:
        by.setdefault(str(r["worker"]), []).append(float(r["cpu_time"]))
    rest = [c for times in by.values() for c in times[1:]]
    return sum(rest) / len(rest) if rest else float("nan")


def _run(policies: list[str], episodes: int, workers: int, log: LogMode, seed_base: int, out: Path,
         device: str, log_format: LogFormat = "both") -> tuple[float, float, list[dict[str, Any]]]:
    from acevis.config import config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.eval import EvalConfig, evaluate
    from acevis.sim.config import SimConfig

    cfg = EvalConfig(policies=policies, episodes=episodes, workers=workers, log=log, log_format=log_format,
                     seed_base=seed_base,
                     loop=LoopConfig(device=device), source="sim", source_config=config_to_dict(SimConfig()))
    t0 = time.perf_counter()
    res = evaluate(cfg, out, progress=False, report=False)
    wall = time.perf_counter() - t0
    n = len(res.new_rows)
    return 3600.0 * n / wall, _steady_eph(res.new_rows), res.new_rows


def recording_cost(policies: list[str], episodes: int, seed_base: int, folder: Path) -> dict[str, float]:
    """Paired, in-process: CPU seconds of the episodes themselves and of writing their
    recordings afterwards (the same records, unthreaded), per format. Less noisy than comparing
    two evaluations: the same episodes, measured back to back in one process."""
    from acevis.bench import torch_threads
    from acevis.core.loop import LoopConfig, run_episode
    from acevis.core.policies import make_policy
    from acevis.core.protocols import ListSink
    from acevis.eval.recording import make_episode_sinks, warm_up_recording
    from acevis.sim import SimSource
    from acevis.sim.config import SimConfig

    with torch_threads(1):  # episodes and writers on one torch thread
        warm_up_recording()
        src = SimSource(SimConfig())
        out = {"episode": 0.0, "both": 0.0, "mcap": 0.0, "rrd": 0.0, "n": 0.0}
        try:
            src.observe(src.reset(0).T_world_cam0)  # warm-up (shader compile)
            for name in policies:
                policy = make_policy(name)
                for i in range(episodes):
                    buf = ListSink()
                    c0 = time.process_time()
                    run_episode(src, policy, seed_base + i, buf, LoopConfig())
                    out["episode"] += time.process_time() - c0
                    for fmt in ("both", "mcap", "rrd"):
                        c0 = time.process_time()
                        sink = make_episode_sinks(folder / f"{fmt}-{name}-{i}", threaded=False, fmt=fmt)
                        buf.replay_into(sink)
                        sink.close()
                        out[fmt] += time.process_time() - c0
                    out["n"] += 1
        finally:
            src.close()
    return out


def run(opts: BenchOptions) -> list[BenchResult]:
    policies = opts.extra.get("policies", "fixed-traj,breyer-ig").split(",")
    episodes = int(opts.extra.get("episodes", 2 if opts.quick else 8))
    note = f"{','.join(policies)}, {episodes} ep/policy, 640x480, load {os.getloadavg()[0]:.1f}"
    out: list[BenchResult] = []
    with tempfile.TemporaryDirectory(prefix="acevis-bench-eval-") as tmp:
        root = Path(tmp)
        w1, s1, rows_one = _run(policies, episodes, 1, "none", 200_000, root / "w1", opts.device)
        w2, s2, rows_none = _run(policies, episodes, 2, "none", 200_000, root / "w2", opts.device)
        out += [
            BenchResult("eval", "episodes/hour, 1 worker (wall)", w1, "ep/h", note),
            BenchResult("eval", "episodes/hour, 2 workers (wall)", w2, "ep/h", note),
            BenchResult("eval", "2 vs 1 workers (wall)", w2 / w1, "x", "target >= 1.8"),
            BenchResult("eval", "episodes/hour, 1 worker (steady)", s1, "ep/h", "first episode per worker dropped"),
            BenchResult("eval", "episodes/hour, 2 workers (steady)", s2, "ep/h", "first episode per worker dropped"),
            BenchResult("eval", "2 vs 1 workers (steady)", s2 / s1 if s1 else float("nan"), "x", "target >= 1.8"),
        ]
        c1, c2 = _steady_cpu(rows_one), _steady_cpu(rows_none)
        out += [
            BenchResult("eval", "worker CPU per episode, 1 worker", c1, "s", "steady"),
            BenchResult("eval", "worker CPU per episode, 2 workers", c2, "s", "steady"),
            BenchResult("eval", "2 vs 1 workers if CPU-bound on free cores (2 c1/c2)", 2 * c1 / c2, "x",
                        "wall ratios need the cores free: with sched autogroup another busy session caps "
                        "this one's share whatever its worker count"),
            BenchResult("eval", "sched autogroup", float(_autogroup()), "on", f"other runnable load {_others():.1f}"),
        ]
        # logging: the same episodes with and without recordings, 2 workers as an evaluation runs
        cpu_none = _steady_cpu(rows_none)
        formats: tuple[LogFormat, ...] = ("both", "mcap")
        for fmt in formats:
            wa, sa, rows = _run(policies, episodes, 2, "all", 200_000, root / f"all-{fmt}", opts.device, fmt)
            files = [f for f in (root / f"all-{fmt}" / "episodes").rglob("*") if f.is_file()]
            cpu_all = _steady_cpu(rows)
            tag = f"--log all --log-format {fmt}"
            out += [
                BenchResult("eval", f"episodes/hour, 2 workers, {tag} (wall)", wa, "ep/h", note),
                BenchResult("eval", f"{tag}: slowdown vs none (wall)", 100.0 * (w2 / wa - 1.0), "%", "target <= 10 %"),
                BenchResult("eval", f"{tag}: slowdown vs none (steady)",
                            100.0 * (s2 / sa - 1.0) if sa else float("nan"), "%", "target <= 10 %"),
                BenchResult("eval", f"{tag}: worker CPU per episode", cpu_all, "s",
                            f"--log none: {cpu_none:.3f} s (steady, all threads)"),
                BenchResult("eval", f"{tag}: CPU overhead vs none", 100.0 * (cpu_all / cpu_none - 1.0), "%",
                            "target <= 10 %; less disturbed by other load"),
                BenchResult("eval", f"{tag}: recording size per episode",
                            sum(f.stat().st_size for f in files) / max(1, len(rows)) / 1e6, "MB", ""),
            ]
        paired = recording_cost(policies, max(1, episodes // 2), 210_000, root / "paired")
        n = max(1.0, paired["n"])
        for fmt in ("both", "mcap", "rrd"):
            out.append(BenchResult("eval", f"recording CPU / episode CPU, {fmt} (paired, in-process)",
                                   100.0 * paired[fmt] / paired["episode"], "%",
                                   f"{paired[fmt] / n:.3f} s vs {paired['episode'] / n:.3f} s per episode"))
    return out
