"""Where tasks run: in this process, in local worker processes, or on a Ray cluster.

All three run the same function -- ``worker.run(task)`` on a worker that ``spec.make_worker()``
builds once per process and keeps for many tasks (:class:`WorkerSpecLike`: the evaluation's
:class:`acevis.eval.worker.WorkerSpec` runs episodes, datagen's
:class:`acevis.train.datagen.DatagenSpec` labels shards) -- and yield ``(task, result)`` pairs as
tasks finish (completion order). Only the caller (the parent) writes results.

A neutral module: evaluation (:mod:`acevis.eval`) and data generation (:mod:`acevis.train`) both
run their tasks here, so neither borrows from the other; it imports nothing of acevis but
:mod:`acevis.config` (``tests/test_layers.py``).
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Protocol

Task = Any
"""A task: anything picklable the worker's ``run`` takes (an EpisodeTask, a shard index, ...)."""


class TaskWorker(Protocol):
    def run(self, task: Any) -> dict[str, Any]: ...

    def close(self) -> None: ...


class WorkerSpecLike(Protocol):
    """Picklable description of a worker, sent once per worker process or actor."""

    torch_threads: int

    def make_worker(self) -> TaskWorker: ...



def describe_task(task: Any) -> str:
    """How error messages name a task (``task.describe()`` when it has one)."""
    d = getattr(task, "describe", None)
    return str(d()) if callable(d) else repr(task)


# --- process-pool entry points (one worker per process) ------------------------------------
_WORKER: TaskWorker | None = None


def enter_worker(spec: WorkerSpecLike) -> TaskWorker:
    """The entry point of a worker process (pool process or Ray actor): set its torch thread count
    (``spec.torch_threads``, the one place a worker's threads are set) and build its worker."""
    import torch

    torch.set_num_threads(max(1, int(spec.torch_threads)))
    return spec.make_worker()


def init_worker(spec: WorkerSpecLike) -> None:
    """``ProcessPoolExecutor`` initializer: ignore Ctrl-C (the parent handles it and stops the
    workers), die with the parent, then :func:`enter_worker`."""
    global _WORKER
    import atexit
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent()
    _WORKER = enter_worker(spec)
    atexit.register(_close_worker)


def _die_with_parent() -> None:
    """Linux: ask the kernel to SIGKILL this process when its parent dies (a killed ``acevis eval``
    or ``datagen`` leaves no orphans computing on)."""
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes
        import os
        import signal

        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        PR_SET_PDEATHSIG = 1
        libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)
    except (OSError, AttributeError):  # no libc.so.6 (musl): orphans then end when their pipe closes
        pass


def _close_worker() -> None:
    if _WORKER is not None:
        try:
            _WORKER.close()
        except Exception:  # the process is exiting anyway; a failing close must not hide results
            pass


def run_task(task: Any) -> dict[str, Any]:
    """Run one task on this process's worker (see :func:`init_worker`)."""
    if _WORKER is None:
        raise RuntimeError("run_task called in a process without init_worker")
    return _WORKER.run(task)


class WorkerCrashedError(RuntimeError):
    """A worker process died (segfault, out of memory); finished episodes are saved."""


class Executor(Protocol):
    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]: ...

    def close(self, cancel: bool = False) -> None: ...


class InlineExecutor:
    """Runs tasks one by one in this process (``--workers 0``: debugging, profiling, tests)."""

    def __init__(self, spec: WorkerSpecLike) -> None:
        self.worker = spec.make_worker()

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]:
        for t in tasks:
            yield t, self.worker.run(t)

    def close(self, cancel: bool = False) -> None:
        self.worker.close()


class ProcessExecutor:
    """``n`` spawned worker processes, each with its own source (built on its first task)."""

    def __init__(self, spec: WorkerSpecLike, n: int) -> None:
        self.n = max(1, int(n))
        self.pool = ProcessPoolExecutor(
            max_workers=self.n, mp_context=mp.get_context("spawn"), initializer=init_worker, initargs=(spec,)
        )

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]:
        # submit a bounded window so an interrupt leaves little queued work behind
        pending: dict[Future[dict[str, Any]], Task] = {}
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
                        f"a worker process died while running {describe_task(task)} (or a task beside "
                        "it); the finished results are saved: rerun the same command to continue"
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

    def __init__(self, spec: WorkerSpecLike, n: int | None, address: str | None) -> None:
        try:
            import ray
        except ImportError as e:
            raise RuntimeError("--ray needs the ray package: pip install 'acevis[ray]'") from e
        self.ray = ray
        if not ray.is_initialized():
            try:
                ray.init(address=None if address in (None, "local") else address, log_to_driver=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                from acevis.config import ConfigError

                first = (str(e).strip().splitlines() or [type(e).__name__])[0][:160]
                raise ConfigError(f"--ray {address}: no Ray cluster there ({first}); start one with `ray start --head` "
                                  "on this machine (then --ray auto), give its address (--ray HOST:6379), or use "
                                  "--ray local for a Ray instance of this process") from None
        cpus = int(ray.cluster_resources().get("CPU", 1))
        self.n = max(1, min(int(n) if n else cpus, cpus))
        actor_cls = ray.remote(num_cpus=1)(_RayWorker)
        self.actors: list[Any] = [actor_cls.remote(spec) for _ in range(self.n)]

    def run(self, tasks: list[Task]) -> Iterator[tuple[Task, dict[str, Any]]]:
        ray = self.ray
        it = iter(tasks)
        pending: dict[Any, tuple[Task, Any]] = {}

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
                        f"a Ray worker died while running {describe_task(task)}; finished results "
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
    """The Ray actor: the worker of :func:`enter_worker`."""

    def __init__(self, spec: WorkerSpecLike) -> None:
        self.worker = enter_worker(spec)

    def run(self, task: Any) -> dict[str, Any]:
        return self.worker.run(task)

    def close(self) -> None:
        self.worker.close()
