"""Re-scoring a recorded step exactly as the run scored it: the recording's own policy, rebuilt from
its recorded configuration, run again on the recorded TSDFs.

A recording's :class:`~acevis.core.records.EpisodeStart` names the policy and holds the resolved
run config (``config["policy_config"]``, ``config["loop"]``, ``config["seed"]``). :class:`PolicyReplay`
builds that policy through the registry (:func:`acevis.core.policies.make_policy`, the code path
``acevis run`` and ``acevis eval`` use), then replays the loop's calls in the loop's order -- for
every step ``detect`` and, unless the loop stopped there, ``plan`` -- on a fresh
:class:`~acevis.core.tsdf.TSDFVolume` of each recorded snapshot, with the random generator seeded
as :func:`acevis.core.loop.run_episode` seeds it. Random draws (the model's grasp centres) then
repeat, so a recording made with the current code and checkpoint re-scores to its recorded
numbers. The candidate poses are the recorded ones (:class:`RecordedViewsSource` answers
``resolve_views`` with them: no robot is needed).

The checkpoint is the recording's own, found by its SHA-256 among the shipped ones
(:mod:`acevis.viewer.checkpoints`), whatever the recorded ``checkpoint`` path says. What cannot be
reproduced is said, not hidden: :attr:`PolicyReplay.notes` lists config fields the recording lacks
(recorded before they existed: today's default is used), fields it has that the policy no longer
knows, a checkpoint that is not shipped, and a commit that differs from the recording's.
"""

from __future__ import annotations

import dataclasses
import threading
import time
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.protocols import ResolvedViews
from acevis.core.records import CandidateView, EpisodeStart, StepRecord


class ReplayUnavailable(RuntimeError):
    """The recording's policy cannot be rebuilt here (unknown name, no checkpoint, bad config)."""


def config_from_record(cls: type, recorded: dict[str, Any] | None) -> tuple[Any, list[str]]:
    """``cls`` (a policy config dataclass) filled from a recorded ``policy_config`` dict, and notes
    on what differs: fields the record lacks (today's default used) or has in excess (ignored).
    Lists become tuples where the field's type is a tuple."""
    recorded = dict(recorded or {})
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs: dict[str, Any] = {}
    notes: list[str] = []
    for name, value in recorded.items():
        if name not in fields:
            notes.append(f"recorded {name}={value!r} is no longer a parameter of the policy (ignored)")
            continue
        if typing.get_origin(hints.get(name)) is tuple and isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    default = cls()
    from acevis.core.policies.base import DetectorChoice, behaviour_before_added

    then = behaviour_before_added(recorded) if issubclass(cls, DetectorChoice) else {}
    for name in fields:
        if name in then:
            kwargs[name] = then[name]
            notes.append(f"the recording has no {name} (recorded before it existed): {then[name]!r}, what "
                         f"the run then did, is used (today's default {getattr(default, name)!r})")
        elif name not in recorded and recorded:
            notes.append(f"the recording has no {name} (recorded before it existed): today's default "
                         f"{getattr(default, name)!r} is used")
    try:
        return cls(**kwargs), notes
    except (TypeError, ValueError) as e:
        raise ReplayUnavailable(f"the recorded policy config does not build {cls.__name__}: {e}") from e


class RecordedViewsSource:
    """The :class:`~acevis.core.protocols.Source` a replayed policy sees: ``resolve_views`` answers
    with the recorded candidates of the step being replayed (in order, as many as asked), so the
    policy scores exactly the recorded poses; nothing can be observed or executed."""

    name = "recording"

    def __init__(self) -> None:
        self._queue: list[CandidateView] = []

    def load(self, candidates: list[CandidateView]) -> None:
        """The candidates the next ``resolve_views`` calls hand out (one step's)."""
        self._queue = list(candidates)

    def resolve_views(self, T_world_cam: NDArray[np.float64]) -> ResolvedViews:
        T = np.asarray(T_world_cam, dtype=np.float64).reshape(-1, 4, 4)
        take, self._queue = self._queue[: len(T)], self._queue[len(T):]
        poses = T.copy()
        reach = np.zeros(len(T), bool)
        for k, c in enumerate(take):
            poses[k], reach[k] = c.T_world_cam, c.reachable
        return ResolvedViews(poses, reach)

    def recorded_views(self) -> None:
        return None

    def reset(self, seed: int) -> Any:
        raise RuntimeError("a replayed recording cannot be reset")

    def observe(self, T_world_cam: NDArray[np.float64]) -> Any:
        raise RuntimeError("a replayed recording cannot take new observations")

    def execute(self, grasp: Any) -> Any:
        raise RuntimeError("a replayed recording cannot execute grasps")

    def close(self) -> None:
        pass


@dataclass
class ReplayedStep:
    """The policy's answer on one recorded step: ``scores`` (K,) of the recorded candidates (NaN
    where the replay scored fewer), its ``chosen`` view, the ``best_quality`` it detected and the
    ``seconds`` its detect + plan took."""

    step: int
    scores: NDArray[np.float64]
    chosen: int | None
    best_quality: float
    seconds: float
    planned: bool = True


@dataclass
class PolicyReplay:
    """Replays one recorded episode's policy (see module docstring); thread-safe, results cached.

    ``start``/``steps``: the recording. ``policy_factory(name, config) -> Policy`` (default: the
    registry's). Raises :class:`ReplayUnavailable` when the policy cannot be built.
    """

    start: EpisodeStart
    steps: list[StepRecord]
    policy_factory: Any = None
    notes: list[str] = field(default_factory=list)
    policy: Any = field(init=False, default=None)
    _done: dict[int, ReplayedStep] = field(init=False, default_factory=dict)
    _lock: threading.Lock = field(init=False, default_factory=threading.Lock)

    def __post_init__(self) -> None:
        from acevis.core.policies import UnknownPolicyError, get_spec, make_policy

        name = self.start.policy
        try:
            spec = get_spec(name)
        except UnknownPolicyError as e:
            raise ReplayUnavailable(str(e)) from e
        recorded = self.start.config.get("policy_config") if isinstance(self.start.config, dict) else None
        if recorded is None:
            self.notes.append(f"the recording holds no policy_config: {name}'s defaults are used")
        cfg, notes = config_from_record(spec.config_cls, recorded)
        self.notes += notes
        cfg, matched = self._own_checkpoint(cfg)
        factory = self.policy_factory or make_policy
        try:
            self.policy = factory(name, cfg)
        except Exception as e:  # a missing checkpoint, a variant mismatch
            raise ReplayUnavailable(f"{name} cannot be built: {type(e).__name__}: {e}") from e
        ck = str(getattr(self.policy, "checkpoint_hash", "") or "")
        if self.start.checkpoint_hash and ck and ck != self.start.checkpoint_hash and not matched:
            self.notes.append(f"recorded with checkpoint {self.start.checkpoint_hash[:10]}, re-scored with {ck[:10]}")
        from acevis.provenance import git_commit

        now = git_commit()
        if self.start.git_commit and now and now.split("-")[0] != self.start.git_commit.split("-")[0]:
            self.notes.append(f"recorded at commit {self.start.git_commit[:10]}, re-scored at {now[:10]}: "
                              "the policy code may differ")
        self.config = cfg
        self._source = RecordedViewsSource()
        self._generator = torch.Generator().manual_seed(self.seed)
        self._next = 0  # the step whose detect the generator is ready for
        self.policy.reset(self.start.setup, self._source)

    def _own_checkpoint(self, cfg: Any) -> tuple[Any, bool]:
        """``cfg`` pointed at the recording's own checkpoint when it is one of the shipped ones
        (found by SHA-256, :mod:`acevis.viewer.checkpoints`); True when a note on a checkpoint that
        cannot be found was added (the generic "re-scored with" note is then not repeated)."""
        sha = self.start.checkpoint_hash
        if not sha or not any(f.name == "checkpoint" for f in dataclasses.fields(cfg)):
            return cfg, False
        from acevis.viewer.checkpoints import file_sha256, recording_checkpoint

        current = str(getattr(cfg, "checkpoint", "") or "")
        if current and Path(current).is_file() and file_sha256(Path(current)) == sha:
            return cfg, False
        match = recording_checkpoint(sha)
        if match.path is None:
            self.notes.append(match.note)
            return cfg, True
        return dataclasses.replace(cfg, checkpoint=str(match.path)), False

    @property
    def seed(self) -> int:
        cfg = self.start.config if isinstance(self.start.config, dict) else {}
        return int(cfg.get("seed", self.start.setup.seed))

    def step(self, i: int) -> ReplayedStep:
        """The policy's scores on recorded step ``i`` (replays steps ``0..i`` once, in order)."""
        if not 0 <= i < len(self.steps):
            raise IndexError(f"step {i} is not in the recording (it has {len(self.steps)})")
        with self._lock:
            while self._next <= i:
                self._done[self._next] = self._replay(self._next)
                self._next += 1
            return self._done[i]

    def _replay(self, i: int) -> ReplayedStep:
        from acevis.core.loop import StepContext

        rec = self.steps[i]
        t0 = time.perf_counter()
        visited = [np.asarray(s.observation.T_world_cam, dtype=np.float64) for s in self.steps[: i + 1]]
        volume = rec.tsdf.to_volume()
        ctx = StepContext(i, self.start.setup, volume, rec.observation, _empty_grasps(), visited, self._source,
                          self._generator)
        grasps = self.policy.detect(ctx)
        ctx.grasps = grasps
        best = grasps.best_index()
        best_q = float(grasps.qualities[best]) if best is not None else 0.0
        k = len(rec.candidates)
        scores = np.full(k, np.nan)
        if not rec.candidates:  # the loop stopped here before planning: so does the replay
            return ReplayedStep(i, scores, None, best_q, time.perf_counter() - t0, planned=False)
        self._source.load(rec.candidates)
        plan = self.policy.plan(ctx)
        got = np.array([c.score for c in plan.candidates], np.float64)[:k]
        scores[: len(got)] = got
        return ReplayedStep(i, scores, plan.chosen, best_q, time.perf_counter() - t0)


def _empty_grasps() -> Any:
    from acevis.core.grasp import GraspSet

    return GraspSet.empty()
