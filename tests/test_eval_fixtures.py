"""Shared pieces of the evaluation tests (no tests here): a seeded analytic source and a
deterministic grasp detector, importable by module name so worker processes (spawn) and Ray
actors can unpickle them."""

from __future__ import annotations

import numpy as np
from analytic_source import AnalyticSource

from acevis.core.grasp import GraspSet
from acevis.core.policies import make_policy
from acevis.core.protocols import ExecutionResult
from acevis.core.records import GraspOutcome


class SeededSource(AnalyticSource):
    """The analytic scene with the target sphere moved by the seed (a different scene per seed).

    execute: success unless (seed + round(100 * quality)) % 4 == 0 -- deterministic, so the
    outcome of a grasp depends on the scene and on the grasp, like a simulator's.
    """

    name = "seeded-analytic"

    def __init__(self) -> None:
        super().__init__()
        self.seed = 0
        self.n_resets = 0

    def reset(self, seed: int):  # type: ignore[no-untyped-def]
        rng = np.random.default_rng(seed)
        self.centers = np.array([[0.5 + rng.uniform(-0.03, 0.03), rng.uniform(-0.03, 0.03), 0.03],
                                 [0.42, 0.0, 0.05]])
        self.seed = int(seed)
        self.n_resets += 1
        return super().reset(seed)

    def execute(self, grasp):  # type: ignore[no-untyped-def]
        self.executed.append(grasp)
        ok = (self.seed + int(round(grasp.quality * 100))) % 4 != 0
        return ExecutionResult(GraspOutcome.SUCCESS if ok else GraspOutcome.FAILURE, {})


class ObservedDetector:
    """One grasp at the bbox centre whose quality grows with the observed share of the TSDF
    (about 0.49 after the first analytic view, 0.73 after four)."""

    def __init__(self, base: float = 0.9, gain: float = 0.5) -> None:
        self.base, self.gain = base, gain

    def detect(self, volume, bbox, view_dir, generator) -> GraspSet:  # type: ignore[no-untyped-def]
        observed = float((volume.weight > 0).float().mean())
        q = float(np.clip(self.base + self.gain * (observed - 0.45), 0.0, 0.99))
        return GraspSet(bbox.center[None], np.eye(3)[None], np.array([0.04]), np.array([q]))


def policy_factory(name: str, cfg):  # type: ignore[no-untyped-def]
    """The registry's policy with the deterministic detector."""
    p = make_policy(name, cfg)
    p.detector = ObservedDetector()
    return p


def low_quality_policy_factory(name: str, cfg):  # type: ignore[no-untyped-def]
    """Qualities below q_max: multi-view policies use their whole budget; some abort."""
    p = make_policy(name, cfg)
    p.detector = ObservedDetector(base=0.8, gain=0.5)
    return p


def fading_policy_factory(name: str, cfg):  # type: ignore[no-untyped-def]
    """Qualities that fall as more is observed (0.93 after the first view, ~0.81 after four): the
    first view's grasp stays the best one seen."""
    p = make_policy(name, cfg)
    p.detector = ObservedDetector(base=0.95, gain=-0.5)
    return p


class BarrierSource(SeededSource):
    """A SeededSource whose construction waits until ``n`` of them exist (in any process), so
    that every worker of a pool is known to take part. ``folder``: a shared empty directory."""

    def __init__(self, folder: str, n: int = 2, timeout: float = 120.0) -> None:
        import os
        import time
        from pathlib import Path

        super().__init__()
        d = Path(folder)
        (d / f"{os.getpid()}").touch()
        t0 = time.time()
        while len(list(d.iterdir())) < n:
            if time.time() - t0 > timeout:
                raise TimeoutError(f"BarrierSource: only {len(list(d.iterdir()))} of {n} sources started")
            time.sleep(0.05)


class SlowPidSource(SeededSource):
    """A SeededSource that writes its process id into ``$ACEVIS_TEST_PID_DIR`` and takes 1 s per
    reset (for killing an evaluation while its workers are busy)."""

    def __init__(self) -> None:
        import os
        from pathlib import Path

        super().__init__()
        (Path(os.environ["ACEVIS_TEST_PID_DIR"]) / str(os.getpid())).touch()

    def reset(self, seed: int):  # type: ignore[no-untyped-def]
        import time

        time.sleep(1.0)
        return super().reset(seed)
