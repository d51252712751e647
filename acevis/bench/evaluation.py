"""Batch-evaluation throughput.

``acevis bench --only eval`` (:func:`run`): episodes per hour of ``acevis eval --preset table1``'s
episodes (the same policies, loop and seeds as Table 1, run in-process by the evaluation's own
:class:`~acevis.eval.worker.EpisodeWorker`, view-budget outcomes included, on one torch thread as
each worker runs), where each episode's wall time goes (:class:`PartTimer`: render, TSDF, model,
IK, physics, logging, other), and the projected time of Table 1 (3,200 episodes on 2 workers)
beside its 25-minute target. Options (``BenchOptions.extra``): ``policies`` (default Table 1's 8,
quick ``top-view,ace-nbv``), ``episodes`` per policy (default 4, quick 1), ``log`` (default
``none``, as Table 1 ran).

``acevis bench --only eval-workers`` (:func:`run_workers`): episodes per hour with 1 and 2 worker
processes on the SAPIEN scene, their ratio (target >= 1.8x on 2 cores), and the cost of
``--log all`` vs ``--log none``. Throughput is reported two ways: *wall* (episodes / wall time of
the whole ``evaluate`` call, worker start-up included) and *steady* (each worker's first episode
dropped, the rest divided by the time the worker spent on them, summed over workers: what a long
evaluation sustains). The logging overhead is also given in worker CPU seconds per episode
(recording threads included), which other processes on the machine disturb less than wall time.
Options: ``policies`` (default ``fixed-traj,breyer-ig``), ``episodes`` per policy and
configuration (default 8, quick 2).
"""

from __future__ import annotations

import functools
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from acevis.eval.spec import LogFormat, LogMode
    from acevis.eval.worker import EpisodeWorker

from acevis.bench import BenchOptions, BenchResult

PARTS: tuple[str, ...] = ("render", "tsdf", "model", "ik", "physics", "logging", "other")
"""Where an episode's wall time goes (:class:`PartTimer`):

- ``render``: SAPIEN depth (``SimWorld.render`` / ``render_depth``: the views and the reset's target check);
- ``tsdf``: TSDF integration (``TSDFVolume.integrate``);
- ``model``: the policy's own computation (``detect`` and ``plan``: grasp detection, imagination,
  information gain, view scoring), less the IK and rendering they call;
- ``ik``: inverse kinematics (``PandaRobot.ik_hand`` / ``solve_camera``: views, ``grasp_reachable``,
  the grasp's plan);
- ``physics``: grasp execution and scene reset (``ArmGraspExecutor.execute``, ``SimWorld.load_layout``,
  ``SimWorld.step``: building the scene, settling, the grasp's simulation), less the IK in them;
- ``logging``: writing the episode's recording (the worker's ``_replay``; 0 with ``--log none``);
- ``other``: the rest of the worker's task (the loop, TSDF snapshots, the row, NumPy glue).
"""

TABLE1_EPISODES = 3200
"""Table 1: 8 policies x 400 scenes."""
TABLE1_WORKERS = 2
TABLE1_TARGET_MIN = 25.0
"""Issue 31: Table 1 in at most 25 minutes on 2 cores."""
TABLE1_SEED_BASE = 1_000_000
"""Table 1's ``--seed-base`` (docs/results/table1/config.json): the bench runs its first scenes."""
TABLE1_EPISODES_CSV = Path(__file__).resolve().parents[2] / "docs" / "results" / "table1" / "episodes.csv"
"""Table 1's committed episodes (a source checkout has them): the bench's episodes are checked against them."""


def compare_with_table1(got: list[EpisodeTiming], csv_path: Path = TABLE1_EPISODES_CSV) -> dict[str, float] | None:
    """The bench's episodes against Table 1's committed run (None without the file): ``same``
    (episodes whose outcome and view count equal Table 1's row of the same policy and seed),
    ``compared`` (episodes that have such a row) and ``time_ratio`` (those rows' mean
    ``episode_time``, the loop's own time, over the mean of all of Table 1's rows: how much
    cheaper or dearer the bench's few scenes are than Table 1's average)."""
    import csv

    if not csv_path.is_file():
        return None
    with csv_path.open(newline="") as f:
        rows = {(r["policy"], int(r["seed"])): r for r in csv.DictReader(f)}
    pairs = [(t, rows[(t.policy, t.seed)]) for t in got if (t.policy, t.seed) in rows]
    same = sum(1 for t, r in pairs if r["outcome"] == t.outcome and int(r["n_views"]) == t.n_views)
    times = [float(r["episode_time"]) for r in rows.values() if r.get("episode_time")]
    mine = [float(r["episode_time"]) for _, r in pairs if r.get("episode_time")]
    ratio = (sum(mine) / len(mine)) / (sum(times) / len(times)) if mine and times else float("nan")
    return {"same": float(same), "compared": float(len(pairs)), "time_ratio": ratio}


@dataclass
class PartTimer:
    """Exclusive wall and CPU seconds per part (:data:`PARTS`) of the calls it wraps.

    :meth:`wrap` replaces ``obj.attr`` (an instance's method, or a class's function) by a timed
    call; a wrapped call made inside another (a policy's plan solving IK) counts for its own part
    and is subtracted from the caller's, so the parts never overlap and their sum is at most the
    time they were measured in. :meth:`restore` puts the originals back.
    """

    wall: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PARTS, 0.0))
    cpu: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PARTS, 0.0))
    _stack: list[list[float]] = field(default_factory=list)
    _patched: list[tuple[Any, str, Any, bool]] = field(default_factory=list)

    def wrap(self, obj: Any, attr: str, part: str) -> None:
        if part not in self.wall:
            raise ValueError(f"PartTimer: unknown part {part!r}; parts are {PARTS}")
        own = attr in getattr(obj, "__dict__", {})
        original = obj.__dict__[attr] if own else None
        fn: Callable[..., Any] = getattr(obj, attr)

        @functools.wraps(fn)
        def timed(*args: Any, **kwargs: Any) -> Any:
            return self._call(part, fn, args, kwargs)

        setattr(obj, attr, timed)
        self._patched.append((obj, attr, original, own))

    def _call(self, part: str, fn: Callable[..., Any], args: tuple[Any, ...], kwargs: dict[str, Any]) -> Any:
        inner = [0.0, 0.0]  # wall and CPU seconds of wrapped calls made inside this one
        self._stack.append(inner)
        w0, c0 = time.perf_counter(), time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            dw, dc = time.perf_counter() - w0, time.process_time() - c0
            self._stack.pop()
            self.wall[part] += dw - inner[0]
            self.cpu[part] += dc - inner[1]
            if self._stack:
                self._stack[-1][0] += dw
                self._stack[-1][1] += dc

    def reset(self) -> None:
        self.wall = dict.fromkeys(PARTS, 0.0)
        self.cpu = dict.fromkeys(PARTS, 0.0)

    def restore(self) -> None:
        for obj, attr, original, own in reversed(self._patched):
            if own:
                setattr(obj, attr, original)
            else:
                delattr(obj, attr)
        self._patched = []


@dataclass
class EpisodeTiming:
    """One timed episode: the worker's task (the episode and its view-budget outcomes)."""

    policy: str
    seed: int
    outcome: str
    n_views: int
    wall: float
    """Wall seconds of ``EpisodeWorker.run`` measured around the call."""
    cpu: float
    """The process's CPU seconds of the call (every thread)."""
    row_wall: float
    """The worker's own ``wall_time`` of the row (measured inside the call)."""
    parts: dict[str, float]
    """Exclusive wall seconds per part (:data:`PARTS`); ``other`` is ``wall`` less the rest."""
    parts_cpu: dict[str, float]


@contextmanager
def instrumented(worker: EpisodeWorker, policies: list[str]) -> Iterator[PartTimer]:
    """A :class:`PartTimer` on ``worker``'s source (a :class:`~acevis.sim.SimSource`), its policies
    and TSDF integration for the block; everything restored after it."""
    from acevis.core.tsdf import TSDFVolume

    timer = PartTimer()
    src = worker.source
    world = src.world
    try:
        timer.wrap(TSDFVolume, "integrate", "tsdf")
        timer.wrap(world, "render", "render")
        timer.wrap(world, "render_depth", "render")
        timer.wrap(world.robot, "ik_hand", "ik")
        timer.wrap(world.robot, "solve_camera", "ik")
        timer.wrap(world, "load_layout", "physics")
        timer.wrap(world, "step", "physics")
        timer.wrap(src.executor, "execute", "physics")
        timer.wrap(src.executor, "plan", "ik")
        timer.wrap(worker, "_replay", "logging")
        for name in policies:
            policy = worker.policy(name)
            for attr in ("detect", "plan", "rescore"):
                if hasattr(policy, attr):
                    timer.wrap(policy, attr, "model")
        yield timer
    finally:
        timer.restore()


def table1_spec(policies: list[str], out: Path, log: LogMode = "none") -> Any:
    """The :class:`~acevis.eval.worker.WorkerSpec` of ``acevis eval --preset table1 --policies ...``
    (the preset's loop, policy and SimConfig values, applied as the command applies them)."""
    import dataclasses

    from acevis.config import config_to_dict
    from acevis.core.loop import LoopConfig
    from acevis.eval.runner import make_worker_spec, resolve_policy_configs
    from acevis.eval.spec import EvalConfig
    from acevis.presets import get_preset, policy_arg_strings
    from acevis.sim.config import SimConfig

    preset = get_preset("table1")
    configs = resolve_policy_configs(policies, policy_arg_strings(preset, policies, batch=True))
    loop = dataclasses.replace(LoopConfig(), **preset.loop)
    sim = dataclasses.replace(SimConfig(), **preset.sim)
    cfg = EvalConfig(policies=policies, episodes=1, workers=1, log=log, seed_base=TABLE1_SEED_BASE, loop=loop,
                     source="sim", source_config=config_to_dict(sim), policy_configs=configs, torch_threads=1)
    return make_worker_spec(cfg, out, command="bench")


def time_table1_episodes(policies: list[str], episodes: int, out: Path, log: LogMode = "none",
                         warm_up: bool = True) -> list[EpisodeTiming]:
    """Run ``episodes`` Table-1 scenes (seeds from :data:`TABLE1_SEED_BASE`) of each policy in this
    process, as an evaluation worker runs them (one torch thread), each timed by part. Sources,
    policies (checkpoints) and, with ``warm_up``, one untimed episode come first, as a worker's
    first episode pays them once."""
    from acevis.bench import torch_threads
    from acevis.eval.worker import EpisodeTask

    spec = table1_spec(policies, out, log)
    worker = spec.make_worker()
    timings: list[EpisodeTiming] = []
    with torch_threads(spec.torch_threads):
        try:
            for name in policies:
                worker.policy(name)  # checkpoints loaded before the clock
            if warm_up:
                worker.run(EpisodeTask(policies[-1], TABLE1_SEED_BASE - 1, -1))
            with instrumented(worker, policies) as timer:
                for i in range(episodes):
                    for name in policies:
                        task = EpisodeTask(name, TABLE1_SEED_BASE + i, i)
                        timer.reset()
                        w0, c0 = time.perf_counter(), time.process_time()
                        row = worker.run(task)
                        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
                        parts = dict(timer.wall)
                        parts_cpu = dict(timer.cpu)
                        parts["other"] = wall - sum(v for k, v in parts.items() if k != "other")
                        parts_cpu["other"] = cpu - sum(v for k, v in parts_cpu.items() if k != "other")
                        timings.append(EpisodeTiming(name, task.seed, str(row.get("outcome")), int(row.get("n_views", 0)),
                                                     wall, cpu,
                                                     float(row["wall_time"]), parts, parts_cpu))
        finally:
            worker.close()
    return timings


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.presets import TABLE1_POLICIES

    default = "top-view,ace-nbv" if opts.quick else ",".join(TABLE1_POLICIES)
    policies = [p for p in opts.extra.get("policies", default).split(",") if p]
    episodes = int(opts.extra.get("episodes", 1 if opts.quick else 4))
    log: Any = opts.extra.get("log", "none")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="acevis-bench-eval-") as tmp:
        got = time_table1_episodes(policies, episodes, Path(tmp), log)
    load1 = os.getloadavg()[0]
    return summarize(got, policies, episodes, log, (load0, load1))


def summarize(got: list[EpisodeTiming], policies: list[str], episodes: int, log: str,
              load: tuple[float, float] = (float("nan"), float("nan"))) -> list[BenchResult]:
    """The figures of :func:`run` from its timed episodes."""
    n = len(got)
    wall = sum(t.wall for t in got)
    cpu = sum(t.cpu for t in got)
    mean_wall, mean_cpu = wall / n, cpu / n
    eph, eph_cpu = 3600.0 / mean_wall, 3600.0 / mean_cpu
    what = (f"--preset table1: {', '.join(policies)}; {episodes} scene(s) each (seeds {TABLE1_SEED_BASE}+), "
            f"{n} episodes, --log {log}, 1 torch thread; load average {load[0]:.1f} -> {load[1]:.1f} on "
            f"{os.cpu_count()} cores")
    per_table = TABLE1_EPISODES / TABLE1_WORKERS
    out = [
        BenchResult("eval", "Table-1 episodes per hour, one worker (wall time)", eph, "ep/h", what),
        BenchResult("eval", "Table-1 episodes per hour, one worker (CPU time)", eph_cpu, "ep/h",
                    "what a worker with a free core would do (the process's CPU seconds, every thread)"),
        BenchResult("eval", "projected Table 1, 3,200 episodes / (2 workers x episodes per hour) (wall time)",
                    per_table * mean_wall / 60.0, "min", "this machine as loaded during the run; 2 workers assumed "
                    "to scale 2x (eval-workers measures it)", limit=TABLE1_TARGET_MIN, limit_label="target"),
        BenchResult("eval", "projected Table 1, same from CPU time (2 free cores)", per_table * mean_cpu / 60.0, "min",
                    "", limit=TABLE1_TARGET_MIN, limit_label="target"),
        BenchResult("eval", "episode time: total (wall)", mean_wall, "s",
                    f"mean of {n}; CPU {mean_cpu:.3f} s; the parts below sum to it"),
    ]
    for part in PARTS:
        pw = sum(t.parts[part] for t in got) / n
        pc = sum(t.parts_cpu[part] for t in got) / n
        out.append(BenchResult("eval", f"episode time: {part}", pw, "s",
                               f"{100.0 * pw / mean_wall:.1f} % of the episode; CPU {pc:.3f} s"))
    check = compare_with_table1(got)
    if check is not None:
        ratio = check["time_ratio"]
        out += [
            BenchResult("eval", "episodes with Table 1's outcome and view count", check["same"], "episodes",
                        f"of {check['compared']:.0f} in docs/results/table1/episodes.csv (same policy and seed)",
                        limit=check["compared"], limit_label="episodes compared"),
            BenchResult("eval", "these scenes' loop time in Table 1's run / its 3,200 episodes' mean", ratio, "x",
                        "episode_time of the same rows in docs/results/table1/episodes.csv: a few scenes are not "
                        "Table 1's average"),
            BenchResult("eval", "projected Table 1 (wall time), scaled to all 400 scenes by that ratio",
                        per_table * mean_wall / 60.0 / ratio if ratio == ratio and ratio > 0 else float("nan"), "min",
                        "the wall-time projection / the ratio above", limit=TABLE1_TARGET_MIN, limit_label="target"),
        ]
    for name in policies:
        mine = [t for t in got if t.policy == name]
        if mine:
            outcomes = ", ".join(f"{t.seed}: {t.outcome} in {t.n_views}" for t in mine)
            out.append(BenchResult("eval", f"episode time, {name}", sum(t.wall for t in mine) / len(mine), "s",
                                   f"CPU {sum(t.cpu for t in mine) / len(mine):.3f} s; {outcomes}"))
    return out


def breakdown_rows(results: list[BenchResult]) -> list[tuple[str, float, float]]:
    """(part, seconds per episode, share of the episode) of :func:`run`'s results."""
    total = next((r.value for r in results if r.name == "episode time: total (wall)"), float("nan"))
    return [(r.name.removeprefix("episode time: "), r.value, r.value / total if total else float("nan"))
            for r in results if r.name.startswith("episode time: ") and not r.name.startswith("episode time: total")]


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


def run_workers(opts: BenchOptions) -> list[BenchResult]:
    """1 vs 2 worker processes and the cost of logging (``acevis bench --only eval-workers``)."""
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
