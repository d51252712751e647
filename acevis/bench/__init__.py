"""Performance benchmarks behind ``acevis bench``.

Each area is a module here with ``run(opts: BenchOptions) -> list[BenchResult]``; results print
as a table (measured numbers and ratios, never pass/fail) and can be saved as JSON.
"""

from __future__ import annotations

import statistics
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

AREAS: dict[str, str] = {
    "tsdf": "acevis.bench.tsdf",
    "sim": "acevis.bench.sim",
    "loop": "acevis.bench.loop",
    "model": "acevis.bench.model",
    "record": "acevis.bench.record",
    "eval": "acevis.bench.evaluation",
    "viewer": "acevis.bench.viewer",
    "datagen": "acevis.bench.datagen",
}
"""Area name -> module; ``acevis bench --only a,b`` picks some."""


@dataclass
class BenchOptions:
    quick: bool = False
    """Fewer repetitions (CI smoke runs)."""
    device: str = "cpu"
    extra: dict[str, str] = field(default_factory=dict)


@dataclass
class BenchResult:
    """One measured number: ``name`` (what), ``value`` in ``unit``, and an optional target/note."""

    area: str
    name: str
    value: float
    unit: str
    note: str = ""


def time_samples(fn: Callable[[], object], repeat: int = 10, warmup: int = 1) -> list[float]:
    """Wall times of ``fn()`` in seconds, ``repeat`` runs after ``warmup`` untimed runs."""
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(max(1, repeat)):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return samples


def time_call(fn: Callable[[], object], repeat: int = 10, warmup: int = 1) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeat`` runs after ``warmup`` runs."""
    return statistics.median(time_samples(fn, repeat, warmup))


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
