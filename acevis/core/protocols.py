"""The two protocols that hold acevis together: where observations come from (:class:`Source`)
and where records go (:class:`Sink`), plus sink combinators."""

from __future__ import annotations

import logging
import queue
import threading
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from acevis.core.grasp import Grasp
from acevis.core.records import EpisodeEnd, EpisodeSetup, EpisodeStart, GraspOutcome, Observation, StepRecord

log = logging.getLogger(__name__)


class UnreachableViewError(RuntimeError):
    """The source cannot place its camera at the requested pose."""


@dataclass
class ResolvedViews:
    """Answer of :meth:`Source.resolve_views`: for each requested look-at pose, the pose the camera
    can actually take (``T_world_cam`` (K, 4, 4), e.g. with another roll about the optical axis)
    and whether it is reachable at all (``reachable`` (K,) bool)."""

    T_world_cam: NDArray[np.float64]
    reachable: NDArray[np.bool_]


@dataclass
class ExecutionResult:
    """What :meth:`Source.execute` reports: the outcome and details (lift height, reason...)."""

    outcome: GraspOutcome
    info: dict[str, Any]


@runtime_checkable
class Source(Protocol):
    """Something that can be observed from camera poses: the SAPIEN scene or a recorded session.

    Optional: a source with a wrist camera on an arm may say where it is mounted, as a
    ``T_hand_cam`` (4, 4) attribute (``SimSource`` does; a bag export then records it).
    """

    name: str

    def reset(self, seed: int) -> EpisodeSetup:
        """Start an episode (a new scene for ``seed``) and say where the target and camera are."""
        ...

    def observe(self, T_world_cam: NDArray[np.float64]) -> Observation:
        """Move the camera to ``T_world_cam`` (4, 4) and take a depth image.

        Raises :class:`UnreachableViewError` when the pose cannot be reached.
        """
        ...

    def resolve_views(self, T_world_cam: NDArray[np.float64]) -> ResolvedViews:
        """Check which of the candidate poses (K, 4, 4) can be reached (roll about the optical axis
        may be changed) without moving anything."""
        ...

    def recorded_views(self) -> NDArray[np.float64] | None:
        """For a recorded session: the only poses that can be observed (K, 4, 4); None otherwise."""
        ...

    def execute(self, grasp: Grasp) -> ExecutionResult:
        """Execute a world-frame grasp and report what happened."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class Sink(Protocol):
    """Receives an episode's messages in order: one start, steps, one end. ``close`` flushes."""

    def start(self, msg: EpisodeStart) -> None: ...

    def step(self, record: StepRecord) -> None: ...

    def end(self, msg: EpisodeEnd) -> None: ...

    def close(self) -> None: ...


class NullSink:
    """Drops everything."""

    def start(self, msg: EpisodeStart) -> None:
        pass

    def step(self, record: StepRecord) -> None:
        pass

    def end(self, msg: EpisodeEnd) -> None:
        pass

    def close(self) -> None:
        pass


class MultiSink:
    """Forwards every message to several sinks, in order."""

    def __init__(self, sinks: list[Sink]) -> None:
        self.sinks = list(sinks)

    def start(self, msg: EpisodeStart) -> None:
        for s in self.sinks:
            s.start(msg)

    def step(self, record: StepRecord) -> None:
        for s in self.sinks:
            s.step(record)

    def end(self, msg: EpisodeEnd) -> None:
        for s in self.sinks:
            s.end(msg)

    def close(self) -> None:
        errors = []
        for s in self.sinks:
            try:
                s.close()
            except Exception as e:  # close every sink even if one fails
                errors.append(e)
        if errors:
            raise errors[0]


class ThreadedSink:
    """Runs a sink on a background thread so a slow writer never stalls the loop.

    Messages are queued in order; ``close`` waits for the queue to drain, then closes the inner
    sink. An exception in the inner sink is re-raised on the next call from the loop's thread.
    Records must not be mutated after they are handed over (the loop never does).
    """

    _STOP = object()

    def __init__(self, inner: Sink, max_queue: int = 64) -> None:
        self.inner = inner
        self._q: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name=f"sink-{type(inner).__name__}", daemon=True)
        self._thread.start()
        self._closed = False

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is self._STOP:
                return
            method, msg = item
            if self._error is not None:
                continue
            try:
                getattr(self.inner, method)(msg)
            except BaseException as e:
                log.exception("sink %s failed in %s", type(self.inner).__name__, method)
                self._error = e

    def _put(self, method: str, msg: Any) -> None:
        if self._error is not None:
            raise RuntimeError(f"sink {type(self.inner).__name__} failed") from self._error
        self._q.put((method, msg))

    def start(self, msg: EpisodeStart) -> None:
        self._put("start", msg)

    def step(self, record: StepRecord) -> None:
        self._put("step", record)

    def end(self, msg: EpisodeEnd) -> None:
        self._put("end", msg)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._q.put(self._STOP)
        self._thread.join()
        self.inner.close()
        if self._error is not None:
            raise RuntimeError(f"sink {type(self.inner).__name__} failed") from self._error


class ListSink:
    """Keeps every message in memory (tests, live viewer, analysis)."""

    def __init__(self) -> None:
        self.starts: list[EpisodeStart] = []
        self.steps: list[StepRecord] = []
        self.ends: list[EpisodeEnd] = []
        self.closed = False

    def start(self, msg: EpisodeStart) -> None:
        self.starts.append(msg)

    def step(self, record: StepRecord) -> None:
        self.steps.append(record)

    def end(self, msg: EpisodeEnd) -> None:
        self.ends.append(msg)

    def close(self) -> None:
        self.closed = True

    def replay_into(self, sink: Sink) -> None:
        """Send every kept message to ``sink`` in order (starts, steps, ends); does not close it."""
        for m in self.starts:
            sink.start(m)
        for r in self.steps:
            sink.step(r)
        for e in self.ends:
            sink.end(e)


__all__ = [
    "ExecutionResult",
    "ListSink",
    "MultiSink",
    "NullSink",
    "Observation",
    "ResolvedViews",
    "Sink",
    "Source",
    "ThreadedSink",
    "UnreachableViewError",
]
