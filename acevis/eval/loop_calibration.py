"""Calibration in the loop: did the qualities the loop trusted come true?

Every executed grasp of an ``acevis eval`` run carries the quality the policy saw when it chose it
(``executed_quality``; with a calibrated checkpoint, the predicted probability that the grasp
succeeds) and its physics outcome. Per policy, over the episodes whose grasp was tried in physics
(outcome ``success`` or ``failure``; aborted and unreachable episodes tried nothing):

- **n**: grasps executed; **mean q**: their mean predicted quality; **success**: the share that
  succeeded (the target came up);
- **ECE**: expected calibration error over 10 equal-width bins, with a 95 % bootstrap interval
  over seeds (:func:`acevis.core.reliability.ece_interval`);
- **noise floor**: the 95th percentile of the ECE that a *perfectly* calibrated predictor would
  show on these qualities by chance (:func:`acevis.core.reliability.ece_noise_floor`): an ECE
  below it cannot be told apart from perfect calibration with this many grasps.

This is not the calibration set of ``acevis calibrate``: the loop stops once q reaches q_max, so
executed qualities cluster high. Mean q above the success rate means the policy trusted its grasps
more than physics bore out (overconfident: it stopped looking too early); below it, the opposite.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from acevis.core.figures import save_figure
from acevis.core.reliability import ece_interval, ece_noise_floor, expected_calibration_error

EXECUTED_OUTCOMES = frozenset({"success", "failure"})
"""Episode outcomes whose grasp was tried in physics."""


@dataclass
class LoopCalibration:
    """How one policy's executed-grasp qualities matched their outcomes (rates in [0, 1])."""

    policy: str
    n: int
    mean_q: float
    success: float
    ece: float
    ece_lo: float
    ece_hi: float
    noise_floor_p95: float
    reliability: list[dict[str, float]] = field(default_factory=list)
    """Per non-empty bin: lo, hi, n, mean_q, success (:func:`expected_calibration_error`)."""


def executed_grasps(rows: Iterable[dict[str, Any]]) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """``{policy: (q, success, seed)}``, each ``(N,)``, over the rows whose grasp was executed
    (outcome success/failure and a finite ``executed_quality``), in first-seen policy order."""
    out: dict[str, tuple[list[float], list[int], list[int]]] = {}
    for r in rows:
        if r.get("outcome") not in EXECUTED_OUTCOMES:
            continue
        try:
            q = float(r.get("executed_quality", ""))
        except (TypeError, ValueError):
            continue
        if not math.isfinite(q):
            continue
        qs, ys, seeds = out.setdefault(str(r["policy"]), ([], [], []))
        qs.append(min(1.0, max(0.0, q)))
        ys.append(1 if r["outcome"] == "success" else 0)
        seeds.append(int(float(r.get("seed", 0) or 0)))
    return {p: (np.asarray(q, np.float64), np.asarray(y, np.float64), np.asarray(s, np.int64))
            for p, (q, y, s) in out.items()}


def loop_calibration(rows: Iterable[dict[str, Any]], order: Sequence[str] | None = None, bins: int = 10,
                     n_boot: int = 1000) -> list[LoopCalibration]:
    """One :class:`LoopCalibration` per policy with at least one executed grasp, policies in
    ``order`` first (then first-seen order)."""
    by = executed_grasps(rows)
    names = [p for p in (order or []) if p in by] + [p for p in by if p not in (order or [])]
    out = []
    for p in names:
        q, y, seeds = by[p]
        ece, table = expected_calibration_error(q, y, bins)
        lo, hi = ece_interval(q, y, seeds, bins, n_boot=n_boot) if len(np.unique(seeds)) > 1 else (math.nan, math.nan)
        floor = ece_noise_floor(q, bins, n_sim=n_boot)[1]
        out.append(LoopCalibration(p, len(q), float(q.mean()), float(y.mean()), ece, lo, hi, floor, table))
    return out


def calibration_table(cals: Sequence[LoopCalibration]) -> str:
    """Markdown: per policy n, mean q, success, mean q - success, ECE [95 % CI] and the noise floor."""
    lines = ["| Policy | Executed | Mean q | Success | Mean q - success | ECE | Noise floor (p95) |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for c in cals:
        ci = f" [{c.ece_lo:.3f}, {c.ece_hi:.3f}]" if not math.isnan(c.ece_lo) else ""
        lines.append(f"| {c.policy} | {c.n} | {c.mean_q:.3f} | {100 * c.success:.1f} % | "
                     f"{100 * (c.mean_q - c.success):+.1f} pts | {c.ece:.3f}{ci} | {c.noise_floor_p95:.3f} |")
    return "\n".join(lines) + "\n"


def plot_loop_reliability(cals: Sequence[LoopCalibration], path: Path) -> None:
    """Reliability diagram of the executed grasps: per policy, success rate against mean predicted
    quality in each bin (marker area ~ grasps in the bin), beside the diagonal of perfect calibration."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 4.6))
    ax.plot([0, 1], [0, 1], color="0.6", lw=1, ls="--", label="perfectly calibrated")
    for c in cals:
        x = [b["mean_q"] for b in c.reliability]
        y = [b["success"] for b in c.reliability]
        (line,) = ax.plot(x, y, lw=1, label=f"{c.policy} (n {c.n}, ECE {c.ece:.3f})")
        ax.scatter(x, y, s=[12 + 200 * b["n"] / max(1, c.n) for b in c.reliability], color=line.get_color(), alpha=0.8)
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.set_xlabel("predicted quality of the executed grasp")
    ax.set_ylabel("success rate in physics")
    ax.set_title("Calibration in the loop (executed grasps)", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)
