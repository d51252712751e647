"""The closed loop of ACE-NBV (paper Alg. 1): observe -> integrate -> predict grasps -> stop? -> plan.

:func:`run_episode` is the one orchestrator: sources produce observations, the policy and its grasp
detector compute, and every result is handed to the sinks as a :class:`StepRecord`. Logging never
changes what is computed; :func:`run_episode` never closes the sinks: the caller does, on every
exit path.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.clearance import arm_clear
from acevis.core.geometry import Bbox, task_frame_for_bbox
from acevis.core.grasp import Grasp, GraspSet
from acevis.core.protocols import ExecutionResult, Sink, Source, UnreachableViewError
from acevis.core.records import (
    CandidateView,
    EpisodeEnd,
    EpisodeSetup,
    EpisodeStart,
    GraspOutcome,
    Observation,
    StepRecord,
    StopReason,
)
from acevis.core.tsdf import TSDFVolume


@dataclass
class LoopConfig:
    """The stopping rule and budget of the closed loop (paper: q_max = 0.95, T_max = 8)."""

    q_max: float = 0.95
    """Stop and grasp as soon as the best current grasp quality exceeds this."""
    t_max: int = 8
    """Most views (observations) per episode, the first one included."""
    q_min: float = 0.9
    """Execute the best grasp at the end only if its quality reaches this; otherwise abort."""
    tsdf_resolution: int = 40
    """TSDF voxels per side."""
    tsdf_size: float = 0.30
    """TSDF cube side in metres (the task frame sits under the target bbox)."""
    execute: bool = True
    """Execute the chosen grasp on the source (off: report the grasp, outcome not_executable)."""
    execute_grasp: Literal["latest", "best-seen"] = "latest"
    """Which grasp is executed: 'latest' (the best grasp of the last step: the paper's rule) or
    'best-seen' (every step's best grasps, re-checked on the final TSDF by the policy's detector;
    the best of them, if it reaches q_min)."""
    pool_per_step: int = 8
    """best-seen: how many of each step's best grasps are kept for the final re-check."""
    reachable_only: bool = False
    """Drop each step's grasps the arm cannot execute (the source's ``grasp_reachable``: inverse
    kinematics of pre-grasp, approach and lift), best first, until the best one left is reachable
    (Breyer et al.'s filter); the stop rule and the executed grasp then use that one. Sources
    without ``grasp_reachable`` keep every grasp."""
    clear_pregrasp: bool = False
    """Also drop grasps whose pre-grasp pose puts the arm's checked links into what the fused map
    observed (the source's ``pregrasp_points`` against the TSDF, :mod:`acevis.core.clearance`): the
    execution fails on any contact there. Sources without ``pregrasp_points`` keep every grasp."""

    def __post_init__(self) -> None:
        from acevis.config import ConfigError, check_device, check_range

        check_device(self.device, "LoopConfig.device")
        check_range("LoopConfig", "q_max", self.q_max, 0.0, 2.0)
        check_range("LoopConfig", "q_min", self.q_min, 0.0, 1.0)
        check_range("LoopConfig", "t_max", self.t_max, 1, 1000, integer=True)
        check_range("LoopConfig", "tsdf_resolution", self.tsdf_resolution, 8, 512, integer=True)
        check_range("LoopConfig", "tsdf_size", self.tsdf_size, 0.0, 5.0, lo_open=True)
        check_range("LoopConfig", "pool_per_step", self.pool_per_step, 1, 10000, integer=True)
        if self.execute_grasp not in ("latest", "best-seen"):
            raise ConfigError(f"LoopConfig.execute_grasp must be 'latest' or 'best-seen', got {self.execute_grasp!r}")
    device: str = "cpu"
    """Torch device for the TSDF and the model (cpu or cuda)."""


class GraspDetector(Protocol):
    """Predicts grasps on the target from the current TSDF."""

    def detect(
        self,
        volume: TSDFVolume,
        bbox: Bbox,
        view_dir: NDArray[np.float64] | None,
        generator: torch.Generator,
    ) -> GraspSet:
        """Grasps (world frame) for the object in ``bbox``; ``view_dir`` (3,) is the optical axis of
        the latest view (the grasp view of a view-aware model)."""
        ...


@dataclass
class StepContext:
    """What a policy sees when it plans (read-only by convention).

    ``cache`` is per-step scratch space shared by the detector and the planner (e.g. the model's
    encoded features, so the TSDF is encoded once per step).
    """

    step: int
    setup: EpisodeSetup
    volume: TSDFVolume
    observation: Observation
    grasps: GraspSet
    visited: list[NDArray[np.float64]]
    source: Source
    generator: torch.Generator
    cache: dict[str, Any] = field(default_factory=dict)


@dataclass
class Plan:
    """A policy's answer: the candidates it scored, the index of the next view (None = stop) and
    the reason when it stops."""

    candidates: list[CandidateView]
    chosen: int | None
    reason: StopReason = StopReason.CONTINUE
    info: dict[str, Any] = field(default_factory=dict)


class Policy(Protocol):
    """A next-best-view policy (see :mod:`acevis.core.policies`)."""

    name: str
    detector: GraspDetector
    stop_on_quality: bool
    checkpoint_hash: str

    def reset(self, setup: EpisodeSetup, source: Source) -> None: ...

    def first_view(self, setup: EpisodeSetup) -> NDArray[np.float64]:
        """The pose of the first observation (usually ``setup.T_world_cam0``)."""
        ...

    def detect(self, ctx: StepContext) -> GraspSet:
        """Grasps on the current TSDF (usually ``self.detector.detect(...)``)."""
        ...

    def plan(self, ctx: StepContext) -> Plan: ...


@dataclass
class EpisodeResult:
    """What :func:`run_episode` returns (the same data the sinks received)."""

    start: EpisodeStart
    steps: list[StepRecord]
    end: EpisodeEnd
    execution: ExecutionResult | None


REACHABLE_CHECKS = 64
"""Most grasps of one step checked for reachability (best first); none reachable among them: the
step has no grasp."""


def drop_unreachable(grasps: GraspSet, reachable: Callable[[Grasp], bool],
                     limit: int = REACHABLE_CHECKS) -> tuple[GraspSet, int]:
    """``grasps`` without the ones ``reachable`` refuses, checked best first until one passes
    (the rest, all below it, are kept unchecked); (the grasps left, how many were dropped). When
    none of the ``limit`` best passes, nothing is left."""
    if not len(grasps):
        return grasps, 0
    order = np.argsort(-np.asarray(grasps.qualities, dtype=np.float64), kind="stable")
    dropped: list[int] = []
    for k, i in enumerate(order):
        if k >= limit:
            return GraspSet.empty(), len(grasps)
        if reachable(grasps[int(i)]):
            keep = np.ones(len(grasps), dtype=bool)
            keep[dropped] = False
            return grasps.select(keep), len(dropped)
        dropped.append(int(i))
    return GraspSet.empty(), len(grasps)


def _best(grasps: GraspSet) -> tuple[int | None, float]:
    i = grasps.best_index()
    return i, (float(grasps.qualities[i]) if i is not None else 0.0)


def resolve_first_view(source: Source, T: NDArray[np.float64]) -> NDArray[np.float64]:
    """The reachable variant (another roll about the optical axis) of a requested first view."""
    res = source.resolve_views(np.asarray(T, dtype=np.float64)[None])
    if not bool(res.reachable[0]):
        raise UnreachableViewError(
            f"the policy's first view (camera at {np.round(T[:3, 3], 3).tolist()}) cannot be reached"
        )
    return res.T_world_cam[0]


def run_episode(
    source: Source,
    policy: Policy,
    seed: int,
    sinks: Sink | None = None,
    config: LoopConfig | None = None,
    run_config: dict[str, Any] | None = None,
    provenance: dict[str, Any] | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> EpisodeResult:
    """Run one closed-loop episode on ``source`` with ``policy`` for ``seed``.

    ``run_config`` (the resolved configuration) and ``provenance`` (versions, git commit) go into
    the :class:`EpisodeStart` so recordings describe themselves. ``on_step`` is called after each
    step (progress display). Sinks are not closed here.
    """
    cfg = config or LoopConfig()
    t_episode = time.perf_counter()
    generator = torch.Generator().manual_seed(int(seed))
    setup = source.reset(seed)
    policy.reset(setup, source)
    prov = provenance or {}
    versions = dict(prov.get("versions", {}))
    if "inference_precision" in prov:  # the model's inference precision (fp32 / bf16) travels with the versions
        versions["inference_precision"] = str(prov["inference_precision"])
    start = EpisodeStart(
        episode_id=uuid.uuid4().hex[:12],
        policy=policy.name,
        setup=setup,
        config=dict(run_config or {}),
        versions=versions,
        checkpoint_hash=policy.checkpoint_hash,
        git_commit=str(prov.get("git_commit", "")),
        source=source.name,
    )
    if sinks is not None:
        sinks.start(start)

    volume = TSDFVolume(
        task_frame_for_bbox(setup.target_bbox, cfg.tsdf_size),
        resolution=cfg.tsdf_resolution,
        size=cfg.tsdf_size,
        device=cfg.device,
    )
    T_next = resolve_first_view(source, policy.first_view(setup))
    visited: list[NDArray[np.float64]] = []
    steps: list[StepRecord] = []
    planning_time = 0.0
    stop = StopReason.CONTINUE
    grasps = GraspSet.empty()
    best_i: int | None = None
    pool: list[GraspSet] = []

    for step in range(max(1, cfg.t_max)):
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        obs = source.observe(T_next)
        t1 = time.perf_counter()
        volume.integrate(obs.depth, obs.intrinsics, obs.T_world_cam, name=f"{source.name} depth")
        t2 = time.perf_counter()
        visited.append(np.asarray(obs.T_world_cam, dtype=np.float64))
        ctx = StepContext(step, setup, volume, obs, GraspSet.empty(), visited, source, generator)
        grasps = policy.detect(ctx)
        reach = getattr(source, "grasp_reachable", None) if cfg.reachable_only else None
        points = getattr(source, "pregrasp_points", None) if cfg.clear_pregrasp else None
        if points is not None:  # reachable (None: no pre-grasp joints) and the arm clear of the map there
            reach = lambda g, points=points: arm_clear(volume, points(g))  # noqa: E731
        n_unreachable = 0
        if reach is not None:
            grasps, n_unreachable = drop_unreachable(grasps, reach)
        ctx.grasps = grasps
        if cfg.execute_grasp == "best-seen" and len(grasps):
            pool.append(step_pool(grasps, step, cfg.pool_per_step))
        t3 = time.perf_counter()
        timings.update(observe=t1 - t0, integrate=t2 - t1, detect=t3 - t2)
        best_i, best_q = _best(grasps)

        plan = Plan([], None)
        if policy.stop_on_quality and best_q > cfg.q_max:
            stop = StopReason.QUALITY_REACHED
        elif step + 1 >= cfg.t_max:
            stop = StopReason.MAX_VIEWS
        else:
            plan = policy.plan(ctx)
            stop = StopReason.CONTINUE if plan.chosen is not None else plan.reason
            if stop is StopReason.CONTINUE and plan.chosen is None:
                stop = StopReason.POLICY_DONE
        t4 = time.perf_counter()
        timings["plan"] = t4 - t3
        timings["step"] = t4 - t0
        planning_time += timings["detect"] + timings["plan"]

        record = StepRecord(
            step=step,
            observation=obs,
            tsdf=volume.snapshot(),
            grasps=grasps,
            best_grasp=best_i,
            candidates=plan.candidates,
            chosen=plan.chosen,
            stop_reason=stop,
            timings=timings,
            info={"best_quality": best_q, "n_grasps": len(grasps), **plan.info,
                  **({"n_unreachable_dropped": n_unreachable} if n_unreachable else {})},
        )
        steps.append(record)
        if sinks is not None:
            sinks.step(record)
        if on_step is not None:
            on_step(record)
        if stop is not StopReason.CONTINUE:
            break
        assert plan.chosen is not None
        T_next = plan.candidates[plan.chosen].T_world_cam

    best_grasp: Grasp | None = grasps[best_i] if best_i is not None else None
    end_info: dict[str, Any] = {}
    if cfg.execute_grasp == "best-seen" and pool:
        seen_best, seen_info = best_seen_grasp(policy, ctx, pool)
        if seen_best is not None:
            best_grasp, end_info = seen_best, dict(seen_info, latest_best_quality=float(best_q))
    execution: ExecutionResult | None = None
    if best_grasp is None or best_grasp.quality < cfg.q_min:
        outcome = GraspOutcome.ABORTED
        executed = None
    elif not cfg.execute:
        outcome, executed = GraspOutcome.NOT_EXECUTABLE, best_grasp
    else:
        execution = source.execute(best_grasp)
        outcome, executed = execution.outcome, best_grasp
    end = EpisodeEnd(
        outcome=outcome,
        executed_grasp=executed,
        n_views=len(steps),
        stop_reason=stop,
        planning_time=planning_time,
        total_time=time.perf_counter() - t_episode,
        info={
            "best_quality": float(best_grasp.quality) if best_grasp is not None else 0.0,
            **end_info,
            **({k: v for k, v in execution.info.items() if _jsonable(v)} if execution else {}),
        },
    )
    if sinks is not None:
        sinks.end(end)
    return EpisodeResult(start, steps, end, execution)


def step_pool(grasps: GraspSet, step: int, keep: int) -> GraspSet:
    """best-seen: the ``keep`` best grasps of ``step`` (``extras["step"]`` tags them)."""
    top = grasps.sorted().select(np.arange(min(keep, len(grasps))))
    top.extras = {"step": np.full(len(top), step)}
    return top


def best_seen_grasp(policy: Policy, ctx: StepContext, pool: list[GraspSet]) -> tuple[Grasp | None, dict[str, Any]]:
    """best-seen's choice: the pooled grasps of every step so far judged again on ``ctx``'s TSDF by
    the policy (:meth:`PolicyBase.rescore`), the best of them with the step it came from; ``None``
    when the re-check keeps none (the caller then executes the latest step's best)."""
    seen = _concat(pool)
    rescored = policy.rescore(ctx, seen) if hasattr(policy, "rescore") else seen.sorted()
    if not len(rescored):
        return None, {}
    src = int(rescored.extras["index"][0]) if "index" in rescored.extras else 0
    return rescored[0], {"executed_from_step": int(seen.extras["step"][src]), "best_seen_quality": float(rescored.qualities[0])}


def _concat(sets: list[GraspSet]) -> GraspSet:
    """One GraspSet of several (extras kept where every set has them)."""
    keys = set.intersection(*(set(g.extras) for g in sets)) if sets else set()
    return GraspSet(np.concatenate([g.centers for g in sets]), np.concatenate([g.rotations for g in sets]),
                    np.concatenate([g.widths for g in sets]), np.concatenate([g.qualities for g in sets]),
                    {k: np.concatenate([g.extras[k] for g in sets]) for k in keys})


def _jsonable(v: Any) -> bool:
    return isinstance(v, bool | int | float | str) or v is None
