"""Where episodes run: in this process, in local worker processes, or on a Ray cluster.

All three run the same function -- :meth:`acevis.eval.worker.EpisodeWorker.run` on a worker
that keeps one source for many episodes -- and yield ``(task, row)`` pairs as episodes finish
(completion order). Only the caller (the parent) writes results.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

from acevis.eval.worker import EpisodeTask, EpisodeWorker, WorkerSpec, init_worker, run_task


class WorkerCrashedError(RuntimeError):
    """A worker process died (segfault, out of memory); finished episodes are saved."""


class Executor(Protocol):
    def run(self, tasks: list[EpisodeTask]) -> Iterator[tuple[EpisodeTask, dict[str, Any]]]: ...

    def close(self, cancel: bool = False) -> None: ...


class InlineExecutor:
    """Runs tasks one by one in this process (``--workers 0``: debugging, profiling, tests)."""

    def __init__(self, spec: WorkerSpec) -> None:
        self.worker = EpisodeWorker(spec)

    def run(self, tasks: list[EpisodeTask]) -> Iterator[tuple[EpisodeTask, dict[str, Any]]]:
        for t in tasks:
            yield t, self.worker.run(t)

    def close(self, cancel: bool = False) -> None:
        self.worker.close()


class ProcessExecutor:
    """``n`` spawned worker processes, each with its own source (built on its first task)."""

    def __init__(self, spec: WorkerSpec, n: int) -> None:
        self.n = max(1, int(n))
        self.pool = ProcessPoolExecutor(
            max_workers=self.n, mp_context=mp.get_context("spawn"), initializer=init_worker, initargs=(spec,)
        )

    def run(self, tasks: list[EpisodeTask]) -> Iterator[tuple[EpisodeTask, dict[str, Any]]]:
        # submit a bounded window so an interrupt leaves little queued work behind
        pending: dict[Future[dict[str, Any]], EpisodeTask] = {}
        it = iter(tasks)
        window = 2 * self.n

        def fill() -> None:
            while len(pending) < window:
                t = next(it, None)
                if t is None:
                    return
                pending[self.pool.submit(run_task, t)] = t

        fill()
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                task = pending.pop(fut)
                try:
                    row = fut.result()
                except BrokenProcessPool as e:
                    raise WorkerCrashedError(
                        f"a worker process died while running {task.policy} seed {task.seed} (or a task beside "
                        "it); the finished episodes are saved: rerun the same command to continue"
                    ) from e
                yield task, row
            fill()

    def close(self, cancel: bool = False) -> None:
        if cancel:
            procs = list(getattr(self.pool, "_processes", {}).values())
            self.pool.shutdown(wait=False, cancel_futures=True)
            for p in procs:  # running episodes are abandoned (they are re-run on resume)
                if p.is_alive():
                    p.terminate()
            for p in procs:
                p.join(timeout=10)
        else:
            self.pool.shutdown(wait=True)


class RayExecutor:
    """One Ray actor per worker (``num_cpus=1`` each), each with its own source.

    ``address``: 'local' starts a local instance; anything else ('auto', 'ray://host:port',
    'host:port') connects to a cluster, unless Ray is already initialised in this process. The
    cluster's nodes need acevis installed (same version) for the actors to import it.
    """

    def __init__(self, spec: WorkerSpec, n: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError as e:
            raise RuntimeError("--ray needs the ray package: pip install 'acevis[eval]'") from e
        self.ray = ray
        if not ray.is_initialized():
            ray.init(address=None if address in (None, "local") else address, log_to_driver=False)
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.n = max(1, min(int(n) if n else cpus, cpus))
        actor_cls = ray.remote(num_cpus=1)(_RayWorker)
        self.actors = [actor_cls.remote(spec) for _ in range(self.n)]

    def run(self, tasks: list[EpisodeTask]) -> Iterator[tuple[EpisodeTask, dict[str, Any]]]:
        ray = self.ray
        it = iter(tasks)
        pending: dict[Any, tuple[EpisodeTask, Any]] = {}

        def submit(actor: Any) -> None:
            t = next(it, None)
            if t is not None:
                pending[actor.run.remote(t)] = (t, actor)

        for a in self.actors:  # two in flight per actor hides the round trip
            submit(a)
            submit(a)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                task, actor = pending.pop(ref)
                try:
                    row = ray.get(ref)
                except ray.exceptions.RayActorError as e:
                    raise WorkerCrashedError(
                        f"a Ray worker died while running {task.policy} seed {task.seed}; finished episodes "
                        "are saved: rerun the same command to continue"
                    ) from e
                yield task, row
                submit(actor)

    def close(self, cancel: bool = False) -> None:
        for a in self.actors:
            try:
                if not cancel:
                    self.ray.get(a.close.remote())
                self.ray.kill(a)
            except Exception:  # an actor already gone is fine at shutdown
                pass
        self.actors = []


class _RayWorker:
    """The Ray actor: an :class:`EpisodeWorker` with the process's thread limit applied."""

    def __init__(self, spec: WorkerSpec) -> None:
        import torch

        torch.set_num_threads(max(1, int(spec.torch_threads)))
        self.worker = EpisodeWorker(spec)

    def run(self, task: EpisodeTask) -> dict[str, Any]:
        return self.worker.run(task)

    def close(self) -> None:
        self.worker.close()
