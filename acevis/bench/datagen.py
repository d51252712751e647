"""Data-generation benchmark: labels per second of ``acevis datagen`` on a few scenes, per worker
and with one worker per core, the cost split (physics trials, rendering + fusion, geometric
rejection) and the shard size per 1,000 scenes. The CPU's fp32 matmul GFLOP/s of the same run is
reported beside it, so numbers from different machines can be compared.

Steady state is what a long run approaches: each worker's first scene pays for the first render
of its process, where lavapipe compiles its shaders (10 s of an 18 s scene on the 2-core AMD EPYC
of 2026-12-22, the same scene 7 s when rendered again), a cost a 300-scene run spreads over 150
scenes per worker; so the steady rate leaves each worker's first shard out
(:func:`steady_labels_per_s`). "With start-up" is the wall clock of the whole short run."""

from __future__ import annotations

import json
import os
import tempfile
import time
from pathlib import Path

from acevis.bench import BenchOptions, BenchResult

AREA = "datagen"


def run(opts: BenchOptions) -> list[BenchResult]:
    from acevis.bench import torch_threads
    from acevis.bench.model import _matmul_gflops
    from acevis.train.datagen import DatagenConfig, run_datagen

    cores = os.cpu_count() or 1
    n1, n2 = (1, 2) if opts.quick else (2, 3 * cores)
    out: list[BenchResult] = []
    with torch_threads(1):
        mm = _matmul_gflops(4)
    with tempfile.TemporaryDirectory(prefix="acevis-bench-datagen-") as tmp:
        cfg = DatagenConfig(scenes=n1, seed=900000, scenes_per_shard=1)
        t0 = time.perf_counter()
        one = run_datagen(cfg, Path(tmp) / "one", workers=1, show_progress=False)
        wall1 = time.perf_counter() - t0
        cfgp = DatagenConfig(scenes=n2, seed=910000, scenes_per_shard=1)
        par = run_datagen(cfgp, Path(tmp) / "par", workers=cores, show_progress=False)
        size = sum(p.stat().st_size for p in (Path(tmp) / "par").glob("shard_*.npz"))
        shards = json.loads((Path(tmp) / "par" / "manifest.json").read_text())["shards"]
    steady, n_steady = steady_labels_per_s(shards, cores)
    out += [
        BenchResult(AREA, f"labels/s, 1 worker ({n1} scenes, incl. start-up)", one["labels"] / wall1, "labels/s",
                    f"{one['labels']} labels, {one['physics_trials']} trials; matmul {mm:.0f} GFLOP/s (1 thread)"),
        BenchResult(AREA, f"labels/s, {cores} workers ({n2} scenes)", par["labels_per_s"], "labels/s",
                    f"incl. start-up; {par['labels'] / max(par['physics_trials'], 1):.2f} labels per physics trial"),
        BenchResult(AREA, f"labels/s, {cores} workers, steady state", steady, "labels/s",
                    f"target >= 150; {n_steady} shards' own seconds, each worker's first scene left out"),
        BenchResult(AREA, "training pairs (observation x labelled view) per second", par["samples"] * cfgp.centres_per_view
                    / par["seconds"], "labels/s", "every labelled grasp seen from each of its observations"),
        BenchResult(AREA, "physics trials per second", par["physics_trials_per_s"], "trials/s", f"{cores} workers"),
        BenchResult(AREA, "shard size per 1,000 scenes", size / max(par["scenes"], 1) * 1000 / 1e9, "GB",
                    "uint8 TSDFs, float16 160x120 depth targets, npz-compressed"),
    ]
    return out


def steady_labels_per_s(shards: list[dict], workers: int) -> tuple[float, int]:
    """``(labels/s of ``workers`` workers in steady state, shards counted)`` from a manifest's shard
    stats (``labels``, ``seconds``, ``pid``, ``shard``): each worker's rate over its shards after its
    first (all of them where a worker ran only one), times the number of workers."""
    by_pid: dict[object, list[dict]] = {}
    for s in shards:
        by_pid.setdefault(s.get("pid"), []).append(s)
    kept = []
    for group in by_pid.values():
        group = sorted(group, key=lambda s: int(s.get("shard", 0)))
        kept += group[1:] if len(group) > 1 else group
    seconds = sum(float(s.get("seconds", 0.0)) for s in kept)
    labels = sum(int(s.get("labels", 0)) for s in kept)
    return labels / max(seconds, 1e-9) * workers, len(kept)
