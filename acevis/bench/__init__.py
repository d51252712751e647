"""Performance benchmarks behind ``acevis bench``.

Each area is a module here with ``run(opts: BenchOptions) -> list[BenchResult]``; results print
as a table (measured numbers and ratios, never pass/fail), each figure beside its limit or peer
measured in the same run (:attr:`BenchResult.limit`), and ``--json`` saves them with the machine
they ran on (:func:`machine_info`: CPU model, threads, torch's matmul GFLOP/s of the same run), the
file the docs performance page is rendered from (``scripts/render_performance.py``).
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import torch

AREAS: dict[str, str] = {
    "tsdf": "acevis.bench.tsdf",
    "sim": "acevis.bench.sim",
    "loop": "acevis.bench.loop",
    "model": "acevis.bench.model",
    "record": "acevis.bench.record",
    "eval": "acevis.bench.evaluation",
    "eval-workers": "acevis.bench.evaluation:run_workers",
    "viewer": "acevis.bench.viewer",
    "datagen": "acevis.bench.datagen",
}
"""Area name -> module (its ``run``) or ``module:function``; ``acevis bench --only a,b`` picks some."""


@dataclass
class BenchOptions:
    quick: bool = False
    """Fewer repetitions (CI smoke runs)."""
    device: str = "cpu"
    extra: dict[str, str] = field(default_factory=dict)


@dataclass
class BenchResult:
    """One measured number: ``name`` (what), ``value`` in ``unit``, and an optional note.

    ``limit`` (same unit) is what the figure is judged against: a hardware limit or a peer
    measured in the same run (Open3D, the matmul rate, the previous algorithm), or a target;
    ``limit_label`` says which. :attr:`ratio` is ``value / limit``.
    """

    area: str
    name: str
    value: float
    unit: str
    note: str = ""
    limit: float | None = None
    limit_label: str = ""

    @property
    def ratio(self) -> float | None:
        if self.limit is None or not self.limit or self.limit != self.limit:
            return None
        return self.value / self.limit

    def as_dict(self) -> dict[str, object]:
        return {"area": self.area, "name": self.name, "value": self.value, "unit": self.unit, "note": self.note,
                "limit": self.limit, "limit_label": self.limit_label, "ratio": self.ratio}


def matmul_gflops(threads: int, repeat: int = 10, n: int = 1024, dtype: torch.dtype | None = None,
                  clock: Callable[[], float] | None = None) -> float:
    """torch's ``n x n`` matmul rate (GFLOP/s, best of ``repeat``) on ``threads`` threads: the
    machine's attainable dense rate, the yardstick of the model figures. ``clock`` defaults to
    :data:`CPU_CLOCK` on one thread, wall time on more."""
    import torch

    dt = torch.float32 if dtype is None else dtype
    clk = clock if clock is not None else (CPU_CLOCK if threads == 1 else time.perf_counter)
    with torch_threads(threads):
        a, b = torch.randn(n, n, dtype=dt), torch.randn(n, n, dtype=dt)
        best = min(time_samples(lambda: a @ b, repeat=repeat, warmup=2, clock=clk))
    return 2 * n**3 / best / 1e9


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo on Linux, else :func:`platform.processor`)."""
    import platform

    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.lower().startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(quick: bool = False) -> dict[str, object]:
    """What a benchmark run ran on: CPU model, cores, torch's threads, versions, load average, and
    the fp32 matmul rate at 1 thread and at torch's default thread count, measured now."""
    import datetime
    import os
    import platform

    import torch

    threads = torch.get_num_threads()
    rep = 5 if quick else 20
    info: dict[str, object] = {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "torch_threads": threads,
        "torch": torch.__version__,
        "python": platform.python_version(),
        "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M"),
        "load_avg": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
        "matmul_gflops_1_thread": matmul_gflops(1, rep),  # CPU time (one thread)
    }
    info[f"matmul_gflops_{threads}_threads"] = matmul_gflops(threads, rep) if threads > 1 else info["matmul_gflops_1_thread"]
    return info


def time_samples(fn: Callable[[], object], repeat: int = 10, warmup: int = 1,
                 clock: Callable[[], float] = time.perf_counter) -> list[float]:
    """Times of ``fn()`` in seconds by ``clock`` (wall time; :data:`CPU_CLOCK` for single-threaded
    work), ``repeat`` runs after ``warmup`` untimed runs."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(max(1, repeat)):
        t0 = clock()
        fn()
        samples.append(clock() - t0)
    return samples


CPU_CLOCK: Callable[[], float] = time.process_time
"""The process's CPU seconds: for work on one thread (torch at 1 thread, the C kernels) the call's own
cost, which other processes on a shared machine disturb far less than wall time (they still share
caches and cores). Figures measured with it say "CPU time"; their limits are measured the same way."""


def interleaved(fns: list[Callable[[], object]], repeat: int = 10, warmup: int = 1,
                clock: Callable[[], float] = time.perf_counter) -> list[list[float]]:
    """Times of each of ``fns`` by ``clock``, run in turns (a, b, c, a, b, c, ...) so that a figure
    and its peer see the same machine load; one list of ``repeat`` samples per function."""
    for _ in range(warmup):
        for f in fns:
            f()
    out: list[list[float]] = [[] for _ in fns]
    for _ in range(max(1, repeat)):
        for f, samples in zip(fns, out, strict=True):
            t0 = clock()
            f()
            samples.append(clock() - t0)
    return out


def time_call(fn: Callable[[], object], repeat: int = 10, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeat`` runs after ``warmup`` runs."""
    return statistics.median(time_samples(fn, repeat, warmup))


def torch_code(fn: Callable[[], object]) -> Callable[[], object]:
    """``fn`` with the C kernels off (``ACEVIS_CKERNEL=0``: the torch code they replaced), the
    environment as it was after each call: the peer a kernel's figure is timed in turns with."""
    import os

    from acevis.core.ckernel import ENV_SWITCH

    def run() -> object:
        before = os.environ.get(ENV_SWITCH)
        os.environ[ENV_SWITCH] = "0"
        try:
            return fn()
        finally:
            if before is None:
                os.environ.pop(ENV_SWITCH, None)
            else:
                os.environ[ENV_SWITCH] = before

    return run


@contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run the block with ``n`` torch CPU threads (a benchmark's own setting: ``acevis bench`` is the
    entry point), then restore the count it had before."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, int(n)))
    try:
        yield
    finally:
        torch.set_num_threads(before)
