"""Running one (policy, seed) episode on a worker-local source: the unit of batch evaluation.

A worker (a local process, a Ray actor, or the parent itself with ``--workers 0``) builds its
source once from a picklable factory (:mod:`acevis.sources`) and keeps it, and its policies, for many episodes.
:meth:`EpisodeWorker.run` runs an episode with :func:`acevis.core.loop.run_episode`, then the
*budget trials* (the outcome the episode would have had with a smaller view budget, see
:mod:`acevis.eval.metrics`), optionally records it, and returns one ``episodes.csv`` row.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acevis.core.loop import EpisodeResult, LoopConfig
from acevis.core.protocols import ListSink
from acevis.core.records import EpisodeSetup, GraspOutcome
from acevis.sources import SourceFactory

PolicyFactory = Callable[[str, Any], Any]
"""A picklable ``(policy name, config dataclass) -> Policy``."""


WARM_UP_SEED = 0
"""Scene used to warm a worker's source up (not an evaluation scene)."""


class WorkerSetupError(RuntimeError):
    """A worker could not build its source or a policy (the evaluation stops; nothing is recorded)."""


@dataclass(frozen=True)
class EpisodeTask:
    """One unit of work: ``policy`` on the scene of ``seed`` (episode index ``episode``)."""

    policy: str
    seed: int
    episode: int

    def describe(self) -> str:
        return f"{self.policy} seed {self.seed}"


def default_policy_factory(name: str, config: Any) -> Any:
    """The registry's policy ``name`` built from ``config`` (None = its defaults)."""
    from acevis.core.policies import make_policy

    return make_policy(name, config)


@dataclass
class WorkerSpec:
    """Everything a worker needs (picklable; sent once per worker)."""

    source_factory: SourceFactory
    policy_configs: dict[str, Any]
    loop: LoopConfig
    out_dir: str
    log: str = "none"
    log_format: str = "both"
    policy_factory: PolicyFactory = default_policy_factory
    run_configs: dict[str, dict[str, Any]] = field(default_factory=dict)
    """Policy -> the resolved config that goes into each recording's EpisodeStart."""
    torch_threads: int = 1
    """Intra-op threads per worker (cores / workers: no oversubscription)."""

    def make_worker(self) -> EpisodeWorker:
        """The worker an executor keeps per process (see :mod:`acevis.executors`)."""
        return EpisodeWorker(self)


def scene_hash(setup: EpisodeSetup) -> str:
    """A short hash of the scene: the target bbox, the initial view and the objects' names/poses
    (rounded to 0.1 mm / 1e-5), so the same seed can be checked to give the same scene."""
    if "scene_hash" in setup.info:
        return str(setup.info["scene_hash"])
    h = hashlib.sha256()
    h.update(np.round(np.asarray(setup.target_bbox.to_list()), 4).tobytes())
    h.update(np.round(np.asarray(setup.T_world_cam0), 4).tobytes())
    for obj in setup.scene:
        h.update(obj.name.encode())
        h.update(np.round(np.asarray(obj.T_world_obj), 4).tobytes())
    return h.hexdigest()[:12]


class EpisodeWorker:
    """A source plus cached policies; runs tasks one after another (not thread-safe)."""

    def __init__(self, spec: WorkerSpec) -> None:
        self.spec = spec
        self._source: Any = None
        self._policies: dict[str, Any] = {}
        self._provenance: dict[str, Any] | None = None
        self.name = f"{socket.gethostname()}:{os.getpid()}"

    @property
    def source(self) -> Any:
        if self._source is None:
            self._source = self.spec.source_factory()
            self._warm_up(self._source)
            if self.spec.log != "none":  # the recording backends' imports (seconds) as well
                from acevis.eval.recording import warm_up_recording

                warm_up_recording()
        return self._source

    @staticmethod
    def _warm_up(source: Any) -> None:
        """One reset and observation before the first episode, so one-off costs (a renderer's
        shader compilation: seconds) do not land in the first episode's time. Best effort."""
        try:
            setup = source.reset(WARM_UP_SEED)
            source.observe(setup.T_world_cam0)
        except Exception:  # a warm-up failure only costs time in the first episode
            pass

    def policy(self, name: str) -> Any:
        if name not in self._policies:
            self._policies[name] = self.spec.policy_factory(name, self.spec.policy_configs.get(name))
        return self._policies[name]

    def close(self) -> None:
        if self._source is not None:
            src, self._source = self._source, None
            src.close()

    def run(self, task: EpisodeTask) -> dict[str, Any]:
        """Run ``task`` and return its ``episodes.csv`` row (never raises for an episode's own
        failure: the row then has outcome 'error' and the traceback's last line)."""
        from acevis.core.loop import run_episode
        from acevis.provenance import provenance

        t0, c0 = time.perf_counter(), time.process_time()
        if self._provenance is None:
            self._provenance = provenance()
        rec_dir = Path(self.spec.out_dir) / "episodes" / f"{task.policy}-seed{task.seed}"
        buffer: ListSink | None = None
        if self.spec.log in ("all", "failures"):
            # kept in memory and written after the episode on this thread: no writer threads
            # competing with the other workers for the cores, and only the selected episodes cost
            # anything (an episode killed half-way is re-run on resume, its recording with it)
            buffer = ListSink()
        run_config = {**self.spec.run_configs.get(task.policy, {}), "seed": task.seed, "episode": task.episode}
        try:  # not an episode's failure: a broken set-up stops the evaluation
            source = self.source
            policy = self.policy(task.policy)
        except Exception as e:
            raise WorkerSetupError(f"worker {self.name}: cannot build the source or policy {task.policy!r}: "
                                   f"{type(e).__name__}: {e}") from e
        result: EpisodeResult | None = None
        error = ""
        try:
            result = run_episode(source, policy, task.seed, buffer, self.spec.loop, run_config, self._provenance)
        except Exception as e:  # the episode's own failure: recorded, the evaluation goes on
            error = "".join(traceback.format_exception_only(type(e), e)).strip().replace("\n", " ")[:500]
        success = result is not None and result.end.outcome is GraspOutcome.SUCCESS
        recording = ""
        if buffer is not None and buffer.starts and (self.spec.log == "all" or not success):
            recording = str(rec_dir)
            self._replay(buffer, rec_dir)
        budget, budget_q = self._budget_outcomes(result, task.seed, policy) if result is not None else ([], [])
        row = self._row(task, result, budget, error, recording)
        row["budget_quality"] = budget_q
        row["wall_time"] = time.perf_counter() - t0
        row["cpu_time"] = time.process_time() - c0
        return row

    def _replay(self, buffer: ListSink, folder: Path) -> None:
        """Write the buffered episode to ``folder`` (replacing a torn one of an earlier try)."""
        from acevis.eval.recording import make_episode_sinks

        if folder.exists():
            shutil.rmtree(folder)
        sinks = make_episode_sinks(folder, threaded=False, fmt=self.spec.log_format)
        try:
            buffer.replay_into(sinks)
        finally:
            sinks.close()

    def _budget_outcomes(self, result: EpisodeResult, seed: int, policy: Any = None) -> tuple[list[str], list[float | None]]:
        """Outcome under a view budget T_max = k, k = 1..loop.t_max, and the quality of the grasp
        that budget's rule picked (None where it picked none): what lets
        :mod:`acevis.eval.thresholds` re-apply a higher q_min later without re-running.

        For k >= the views the episode took, it is the episode's own outcome (the loop had
        stopped by then). For smaller k the loop would have stopped after view k and executed
        the grasp its rule picks there if its quality reached q_min (else aborted): that step's
        best grasp, or with ``execute_grasp = best-seen`` the best of steps 1..k's pooled grasps
        re-checked by ``policy`` on view k's TSDF. Everything up to view k is identical, so that
        grasp is executed on a fresh reset of the same seed (the scene is deterministic) after
        moving the camera through views 1..k again. Identical grasps are executed once.
        """
        cfg = self.spec.loop
        n = len(result.steps)
        final = result.end.outcome.value
        executed = result.end.executed_grasp
        final_q = float(executed.quality) if executed is not None else result.end.info.get("best_quality")
        done: dict[bytes, str] = {}
        if executed is not None:
            done[_grasp_key(executed)] = final
        out: list[str] = []
        qualities: list[float | None] = []
        for k in range(1, max(1, cfg.t_max) + 1):
            if k >= n:
                out.append(final)
                qualities.append(final_q)
                continue
            rec = result.steps[k - 1]
            g = rec.grasps[rec.best_grasp] if rec.best_grasp is not None else None
            if cfg.execute_grasp == "best-seen" and policy is not None:
                seen = self._best_seen_at(result, k, policy, seed)
                g = seen if seen is not None else g
            qualities.append(float(g.quality) if g is not None else None)
            if g is None or g.quality < cfg.q_min:
                out.append(GraspOutcome.ABORTED.value)
                continue
            if not cfg.execute:
                out.append(GraspOutcome.NOT_EXECUTABLE.value)
                continue
            key = _grasp_key(g)
            if key not in done:
                try:
                    self.source.reset(seed)
                    self._replay_views([s.observation.T_world_cam for s in result.steps[:k]])
                    done[key] = self.source.execute(g).outcome.value
                except Exception:
                    done[key] = "error"
            out.append(done[key])
        return out, qualities

    def _best_seen_at(self, result: EpisodeResult, k: int, policy: Any, seed: int) -> Any:
        """best-seen's grasp had the loop stopped after view k (None: the re-check kept none)."""
        import torch

        from acevis.core.loop import StepContext, best_seen_grasp, step_pool

        steps = result.steps[:k]
        pool = [step_pool(s.grasps, s.step, self.spec.loop.pool_per_step) for s in steps if len(s.grasps)]
        if not pool:
            return None
        rec = steps[-1]
        ctx = StepContext(rec.step, result.start.setup, rec.tsdf.to_volume(self.spec.loop.device), rec.observation,
                          rec.grasps, [s.observation.T_world_cam for s in steps], self.source,
                          torch.Generator().manual_seed(int(seed)))
        return best_seen_grasp(policy, ctx, pool)[0]

    def _replay_views(self, poses: list[Any]) -> None:
        """Put the camera (the arm) through the episode's first views again, so the grasp starts
        from the state it would have started from (the arm's IK is seeded by its current joints).
        Uses the source's ``move_camera`` (no rendering) when it has one, else ``observe``."""
        move = getattr(self.source, "move_camera", None) or self.source.observe
        for T in poses:
            move(T)

    def _row(self, task: EpisodeTask, result: EpisodeResult | None, budget: list[str], error: str,
             recording: str) -> dict[str, Any]:
        base: dict[str, Any] = {
            "policy": task.policy,
            "seed": task.seed,
            "episode": task.episode,
            "worker": self.name,
            "recording": recording,
            "checkpoint_hash": getattr(self._policies.get(task.policy), "checkpoint_hash", ""),
        }
        if result is None:
            return {**base, "outcome": "error", "success": 0, "n_views": 0, "error": error or "unknown error"}
        end, steps = result.end, result.steps
        chosen_scores = [
            (s.candidates[s.chosen].score if s.chosen is not None else None) for s in steps
        ]
        return {
            **base,
            "outcome": end.outcome.value,
            "success": end.outcome is GraspOutcome.SUCCESS,
            "n_views": end.n_views,
            "stop_reason": end.stop_reason.value,
            "best_quality": float(end.info.get("best_quality", steps[-1].best_quality if steps else 0.0)),
            "executed_quality": float(end.executed_grasp.quality) if end.executed_grasp is not None else None,
            "exec_reason": str(end.info.get("reason", "")) if end.executed_grasp is not None else "",
            "planning_time": float(end.planning_time),
            "episode_time": float(end.total_time),
            "robot_time": robot_time(result),
            "budget_outcomes": budget,
            "step_best_quality": [float(s.best_quality) for s in steps],
            "step_chosen_score": chosen_scores,
            "step_n_reachable": [sum(1 for c in s.candidates if c.reachable) for s in steps],
            "step_plan_time": [float(s.timings.get("detect", 0.0) + s.timings.get("plan", 0.0)) for s in steps],
            "scene_hash": scene_hash(result.start.setup),
            "target_bbox": [float(v) for v in result.start.setup.target_bbox.to_list()],
            "error": error,
        }


def robot_time(result: EpisodeResult) -> float | None:
    """Seconds on the source's clock from the episode's start (``setup.info["clock_start"]``) to
    its end (the executed grasp's ``stamp``, else the last observation's); None without a clock."""
    start = result.start.setup.info.get("clock_start")
    if start is None or not result.steps:
        return None
    end = result.end.info.get("stamp", result.steps[-1].observation.stamp)
    return round(float(end) - float(start), 4)


def _grasp_key(g: Any) -> bytes:
    return np.round(np.asarray(g.pose, dtype=np.float64), 9).tobytes() + np.array([g.width, g.quality], dtype=np.float64).tobytes()
