"""The batch evaluation orchestrator: plan the missing episodes, run them, append, tabulate.

:func:`evaluate` is resumable: ``DIR/episodes.csv`` holds every finished (policy, seed); a rerun
with the same configuration runs only what is missing, and refuses (:class:`ResumeMismatchError`)
when the folder came from a different configuration. Episode i of every policy uses seed
``seed_base + i``, so all policies see the same scenes. Tasks are interleaved seed-major
(seed 0 of every policy, then seed 1, ...) so a partial run compares policies on the same scenes.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import os
import platform
import shlex
import signal
import sys
import threading
import time
from collections.abc import Collection, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from acevis.eval.metrics import SINGLE_VIEW_POLICIES
from acevis.eval.spec import EvalConfig, identity_differences
from acevis.eval.store import COLUMNS, EpisodeStore, check_against_config, read_rows
from acevis.eval.worker import EpisodeTask, PolicyFactory, WorkerSpec, default_policy_factory
from acevis.sources import SourceFactory, parse_source

EVAL_SOURCE_KINDS = ("sim", "factory")
"""The source kinds an evaluation runs on (a recorded bag is one scene, whatever the seed)."""


class ResumeMismatchError(RuntimeError):
    """The output folder holds episodes of a different configuration."""


class PolicySetupError(RuntimeError):
    """A policy cannot be built (missing checkpoint, bad parameter): nothing was run."""


@dataclass
class EvalResult:
    """What :func:`evaluate` did."""

    out_dir: Path
    new_rows: list[dict[str, Any]]
    n_existing: int
    n_missing: int
    """Episodes that were missing when this run started."""
    interrupted: bool = False
    report: Any = None
    wall_time: float = 0.0
    skipped: Collection[EpisodeTask] = field(default_factory=list)
    """Missing tasks not run because of ``max_new``."""


@dataclass(frozen=True)
class MissingTasks:
    """The episodes of an evaluation that ``done`` lacks, in seed order (every policy of a seed
    before the next seed), from the ``skip``-th on, at most ``limit``: a lazy sequence, so memory
    stays bounded for any ``--episodes`` (its length is counted, its tasks made as they are run)."""

    policies: tuple[str, ...]
    seed_base: int
    episodes: int
    done: frozenset[tuple[str, int]]
    skip: int = 0
    limit: int | None = None

    def _all_missing(self) -> int:
        pols = set(self.policies)
        hi = self.seed_base + self.episodes
        present = sum(1 for p, seed in self.done if p in pols and self.seed_base <= seed < hi)
        return self.episodes * len(self.policies) - present

    def __len__(self) -> int:
        n = max(0, self._all_missing() - self.skip)
        return n if self.limit is None else min(n, self.limit)

    def __bool__(self) -> bool:
        return len(self) > 0

    def __iter__(self) -> Iterator[EpisodeTask]:
        k = 0
        n = len(self)
        for i in range(self.episodes):
            for p in self.policies:
                seed = self.seed_base + i
                if (p, seed) in self.done:
                    continue
                if k >= self.skip:
                    if k - self.skip >= n:
                        return
                    yield EpisodeTask(p, seed, i)
                k += 1

    def __contains__(self, task: object) -> bool:
        return any(t == task for t in self)

    def first(self, n: int) -> MissingTasks:
        return dataclasses.replace(self, limit=n if self.limit is None else min(n, self.limit))

    def after(self, n: int) -> MissingTasks:
        return dataclasses.replace(self, skip=self.skip + n, limit=None)


def resolve_policy_configs(names: Sequence[str], policy_args: Sequence[str] = ()) -> dict[str, Any]:
    """Each policy's config: its defaults with ``policy_args`` applied.

    ``policy_args`` are ``POLICY.KEY=VALUE`` (one policy) or ``KEY=VALUE`` (every listed policy
    that has KEY; an error if none has it). Raises UnknownPolicyError / ValueError.
    """
    import dataclasses

    from acevis.core.policies import get_spec, parse_policy_args

    specs = {n: get_spec(n) for n in names}
    per: dict[str, list[str]] = {n: [] for n in names}
    for arg in policy_args:
        key = arg.split("=", 1)[0]
        if "." in key:
            pol, rest = arg.split(".", 1)
            if pol not in specs:
                raise ValueError(f"--policy-arg {arg!r}: {pol!r} is not among the evaluated policies {list(names)}")
            per[pol].append(rest)
        else:
            k = key.strip().replace("-", "_")
            owners = [n for n, s in specs.items() if k in {f.name for f in dataclasses.fields(s.config_cls)}]
            if not owners:
                raise ValueError(f"--policy-arg {arg!r}: none of {list(names)} has a parameter {k!r}")
            for n in owners:
                per[n].append(arg)
    out: dict[str, Any] = {}
    for n, spec in specs.items():
        over = parse_policy_args(n, per[n])
        out[n] = dataclasses.replace(spec.config_cls(), **over)
    return out


def _source_factory(cfg: EvalConfig) -> SourceFactory:
    """The workers' source factory from ``cfg.source`` (the registry's spec, :mod:`acevis.sources`);
    for ``sim`` the SimConfig comes from ``cfg.source_config``, which is then the resolved one."""
    spec = parse_source(cfg.source, EVAL_SOURCE_KINDS)
    if spec.kind != "sim":
        return spec.factory()
    from acevis.config import config_to_dict
    from acevis.sim.config import SimConfig

    sim_cfg = SimConfig(**cfg.source_config) if cfg.source_config else SimConfig()
    cfg.source_config = config_to_dict(sim_cfg)
    return spec.factory(sim_cfg)


def make_worker_spec(cfg: EvalConfig, out_dir: str | Path, source_factory: SourceFactory | None = None,
                     policy_factory: PolicyFactory = default_policy_factory, command: str = "eval") -> WorkerSpec:
    """What the workers of ``cfg`` need to run its episodes into ``out_dir``: the source factory
    (``source_factory``; None: ``cfg.source`` through the registry), each policy's config (built by
    ``policy_factory`` in the worker), the loop, the logging and the run config each recording's
    EpisodeStart holds (``command`` names what ran it). :func:`evaluate` and the web app's re-run of
    one episode (:mod:`acevis.viewer.rerun_episode`) both build their workers here."""
    from acevis.config import config_to_dict

    return WorkerSpec(
        source_factory=source_factory if source_factory is not None else _source_factory(cfg),
        policy_configs=dict(cfg.policy_configs),
        loop=cfg.loop,
        out_dir=str(out_dir),
        log=cfg.log,
        log_format=cfg.log_format,
        policy_factory=policy_factory,
        run_configs={
            p: {"command": command, "policy": p, "loop": config_to_dict(cfg.loop),
                "policy_config": config_to_dict(cfg.policy_configs[p]), "source": cfg.source,
                "sim": cfg.source_config, "eval_dir": str(out_dir)}
            for p in cfg.policies
        },
        torch_threads=cfg.torch_threads,
    )


def _hardware() -> dict[str, Any]:
    info: dict[str, Any] = {"host": platform.node(), "machine": platform.machine(), "cpus": os.cpu_count()}
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                info["cpu"] = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        import torch

        info["cuda"] = torch.cuda.get_device_name(0) if torch.cuda.is_available() else None
    except Exception:  # torch without CUDA support or a broken driver: report none
        info["cuda"] = None
    return info


def _make_executor(cfg: EvalConfig, spec: WorkerSpec, n_tasks: int) -> Any:
    from acevis.executors import InlineExecutor, ProcessExecutor, RayExecutor

    if cfg.ray:
        return RayExecutor(spec, cfg.workers or None, cfg.ray)
    if cfg.workers == 0:
        return InlineExecutor(spec)
    return ProcessExecutor(spec, min(cfg.workers, max(1, n_tasks)))


class _Progress:
    """tqdm bar with the running SR per policy (resumed episodes included)."""

    def __init__(self, total: int, rows: list[dict[str, Any]], policies: Sequence[str], enabled: bool) -> None:
        self.counts = {p: [0, 0] for p in policies}
        for r in rows:
            self._count(r)
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc="acevis eval", unit="ep", dynamic_ncols=True, file=sys.stderr,
                            mininterval=0.5 if sys.stderr.isatty() else 30.0)
            self.bar.set_postfix_str(self._text(), refresh=False)

    def _count(self, r: dict[str, Any]) -> None:
        c = self.counts.setdefault(r["policy"], [0, 0])
        if r["outcome"] != "error":
            c[1] += 1
            c[0] += int(r["outcome"] == "success")

    def _text(self) -> str:
        return " | ".join(f"{p} SR {s / n:.0%} ({n})" if n else f"{p} -" for p, (s, n) in self.counts.items())

    def update(self, row: dict[str, Any]) -> None:
        self._count(row)
        if self.bar is not None:
            self.bar.set_postfix_str(self._text(), refresh=False)
            self.bar.update(1)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _sigterm_to_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt(f"signal {signum}")


def _rewrite_without(path: Path, drop: set[tuple[str, int]]) -> None:
    """Rewrite episodes.csv without the rows keyed in ``drop`` (atomic rename)."""
    rows = [r for r in read_rows(path) if (r["policy"], int(r["seed"])) not in drop]
    tmp = path.with_suffix(".csv.tmp")
    if tmp.exists():
        tmp.unlink()
    with EpisodeStore(tmp) as st:
        for r in rows:
            st.append({k: r.get(k, "") for k in COLUMNS})
    os.replace(tmp, path)


def evaluate(
    cfg: EvalConfig,
    out_dir: str | Path,
    *,
    source_factory: SourceFactory | None = None,
    policy_factory: PolicyFactory = default_policy_factory,
    progress: bool = True,
    max_new: int | None = None,
    command: Sequence[str] | None = None,
    report: bool = True,
    handle_sigterm: bool = True,
) -> EvalResult:
    """Run (or continue) the evaluation ``cfg`` into ``out_dir``.

    ``source_factory``: picklable zero-argument callable giving a Source per worker (default:
    ``cfg.source`` through :func:`acevis.sources.parse_source`; ``sim`` with ``cfg.source_config``). ``policy_factory``: picklable ``(name, config) ->
    Policy``. ``max_new``: run at most this many of the missing episodes (then stop cleanly).
    A KeyboardInterrupt (Ctrl-C, or SIGTERM: with ``handle_sigterm`` and called from the main
    thread, SIGTERM is turned into one for the duration of the call) stops the workers, keeps
    every finished row, writes the table and returns with ``interrupted=True``.
    """
    t_start = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    csv_path, cfg_path = out / "episodes.csv", out / "config.json"

    for name in cfg.policies:  # defaults for missing configs; validates the names
        if name not in cfg.policy_configs:
            cfg.policy_configs.update(resolve_policy_configs([name]))
    single_view: list[str] = []
    for name in cfg.policies:  # build each policy once here: early errors, checkpoint hashes
        try:
            pol = policy_factory(name, cfg.policy_configs[name])
        except Exception as e:
            raise PolicySetupError(f"policy {name!r} cannot be built: {type(e).__name__}: {e}") from e
        cfg.checkpoints.setdefault(name, str(getattr(pol, "checkpoint_hash", "") or ""))
        if bool(getattr(pol, "single_view", name in SINGLE_VIEW_POLICIES)):
            single_view.append(name)
        del pol
    if source_factory is None:
        source_factory = _source_factory(cfg)
    if cfg.log != "none":
        from acevis.eval.recording import check_recording_available

        check_recording_available()

    # --- resume: compare with what the folder holds --------------------------------------
    existing_cfg = json.loads(cfg_path.read_text()) if cfg_path.exists() else None
    rows = read_rows(csv_path)
    if existing_cfg is not None and rows:
        check_against_config(rows, csv_path, existing_cfg)
        diffs = identity_differences(existing_cfg.get("identity", {}), cfg.identity())
        if diffs:
            raise ResumeMismatchError(
                f"{out} holds {len(rows)} episodes of a different configuration:\n  " + "\n  ".join(diffs[:20])
                + "\nUse another --out folder, or rerun with the original options to continue it."
            )
    hashes = {p: cfg.config_hash(p) for p in cfg.policies}
    bad = sorted({r["policy"] for r in rows if r["policy"] in hashes and r.get("config_hash") != hashes[r["policy"]]})
    if bad:
        raise ResumeMismatchError(
            f"{csv_path}: episodes of {bad} were run with a different configuration (config_hash differs; "
            "a changed policy config, loop/sim option or model checkpoint). Use another --out folder."
        )
    if cfg.retry_errors:
        errs = {(r["policy"], int(r["seed"])) for r in rows if r["outcome"] == "error" and r["policy"] in hashes}
        if errs:
            _rewrite_without(csv_path, errs)
            rows = read_rows(csv_path)
    done = {(r["policy"], int(r["seed"])) for r in rows}
    missing = MissingTasks(tuple(cfg.policies), cfg.seed_base, cfg.episodes, frozenset(done))
    todo = missing if max_new is None else missing.first(max(0, int(max_new)))

    # --- config.json: the resolved config, merged with what was there --------------------
    merged = cfg.to_dict()
    runs: list[dict[str, Any]] = []
    if existing_cfg is not None:
        old_pols = list(existing_cfg.get("policies", []))  # the table keeps its order; new policies go last
        merged["policies"] = old_pols + [p for p in cfg.policies if p not in old_pols] if rows else list(cfg.policies)
        merged["episodes"] = max(cfg.episodes, int(existing_cfg.get("episodes", 0))) if rows else cfg.episodes
        if rows:
            for p, v in existing_cfg.get("identity", {}).get("policies", {}).items():
                merged["identity"]["policies"].setdefault(p, v)
        runs = list(existing_cfg.get("runs", [])) if rows else []
        if rows:
            single_view += [p for p in existing_cfg.get("single_view_policies", []) if p not in cfg.policies]
    merged["single_view_policies"] = single_view
    from acevis.provenance import provenance

    run_entry: dict[str, Any] = {
        "started": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": " ".join(shlex.quote(a) for a in (command if command is not None else sys.argv)),
        "hardware": _hardware(),
        "workers": cfg.workers,
        "ray": cfg.ray,
        "log": cfg.log,
        "log_format": cfg.log_format,
        "missing_at_start": len(missing),
        **provenance(),
    }
    merged["runs"] = runs + [run_entry]

    def save_config() -> None:
        tmp = cfg_path.with_suffix(".json.tmp")
        tmp.write_text(json.dumps(merged, indent=2, default=str))
        os.replace(tmp, cfg_path)

    save_config()

    # --- run ------------------------------------------------------------------------------
    spec = make_worker_spec(cfg, out, source_factory, policy_factory)
    result = EvalResult(out, [], len(rows), len(missing), skipped=missing.after(len(todo)))
    bar = _Progress(len(todo), rows, merged["policies"], progress)
    executor = None
    old_handler = None
    if handle_sigterm and threading.current_thread() is threading.main_thread():
        old_handler = signal.signal(signal.SIGTERM, _sigterm_to_interrupt)
    try:
        if todo:
            executor = _make_executor(cfg, spec, len(todo))
            with EpisodeStore(csv_path) as store:
                for task, row in executor.run(todo):
                    row["config_hash"] = hashes[task.policy]
                    store.append(row)
                    result.new_rows.append(row)
                    bar.update(row)
            executor.close()
            executor = None
    except KeyboardInterrupt:
        result.interrupted = True
    finally:
        if old_handler is not None:
            signal.signal(signal.SIGTERM, old_handler)
        if executor is not None:
            executor.close(cancel=True)
        bar.close()
        run_entry["finished"] = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
        run_entry["new_episodes"] = len(result.new_rows)
        run_entry["interrupted"] = result.interrupted
        run_entry["wall_time_s"] = round(time.perf_counter() - t_start, 1)
        save_config()
    if report and csv_path.exists():
        from acevis.eval.report import write_report

        result.report = write_report(out, order=merged["policies"])
    result.wall_time = time.perf_counter() - t_start
    return result
