"""What an evaluation would have reported with a higher q_min, from its own episodes (no re-run).

q_min only decides, once the loop has stopped, whether the chosen grasp is executed or the
episode is aborted: the views, the chosen grasp and its physics outcome do not depend on it. So
a run made with ``q_min = q0`` gives the exact outcome for every ``q >= q0``: an episode whose
executed grasp has a quality below ``q`` becomes *aborted*; everything else stays. Lower values
cannot be recovered (an aborted episode executed nothing): run with ``--q-min 0`` to sweep them
all. The qualities are the ones the run used (its checkpoint's calibration).

The same holds for every view budget k (the k-views SR): each budget trial's grasp quality is in
the ``budget_quality`` column. Rows written before that column existed fall back to the step's
best quality under the paper's rule (``--execute-grasp latest``: the budget-k grasp *is* step
k's best); under ``best-seen`` their k-views SR is unknown and reported as N/A.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from acevis.core.figures import save_figure
from acevis.eval.metrics import Interval, wilson

ABORTED = "aborted"
_EXECUTED = frozenset({"success", "failure", "not_executable"})


class ThresholdError(ValueError):
    """A q_min that the run's episodes cannot answer (below the q_min it ran with)."""


def _floats(cell: Any) -> list[float]:
    """A ``;``-list cell as floats (NaN for empty entries)."""
    if isinstance(cell, list | tuple):
        return [math.nan if v in ("", None) else float(v) for v in cell]
    text = str(cell or "")
    return [math.nan if v == "" else float(v) for v in text.split(";")] if text else []


def _quality(row: dict[str, Any]) -> float:
    v = row.get("executed_quality", "")
    return math.nan if v in ("", None) else float(v)


def budget_qualities(row: dict[str, Any], execute_grasp: str) -> list[float] | None:
    """The quality of each budget-k grasp of ``row`` (k = 1 first), or None where unknown."""
    recorded = _floats(row.get("budget_quality", ""))
    if recorded:
        return recorded
    if execute_grasp != "latest":
        return None
    steps = _floats(row.get("step_best_quality", ""))
    n = int(float(row.get("n_views", 0) or 0))
    outcomes = str(row.get("budget_outcomes", "") or "").split(";")
    final = _quality(row)
    return [steps[k] if k + 1 < n and k < len(steps) else final for k in range(len(outcomes))]


def rethreshold(rows: Iterable[dict[str, Any]], q_min: float, run_q_min: float,
                execute_grasp: str = "latest") -> tuple[list[dict[str, Any]], bool]:
    """``rows`` (one run's episodes.csv rows) as if the run had used ``q_min``.

    Returns the new rows and whether their k-views outcomes are exact (False: some rows lack
    their budget qualities; their ``budget_outcomes`` are then left as they were). Raises
    :class:`ThresholdError` for ``q_min < run_q_min``."""
    if q_min < run_q_min - 1e-12:
        raise ThresholdError(f"q_min {q_min:g} is below the q_min the run used ({run_q_min:g}): its aborted "
                             "episodes executed nothing, so their outcome is unknown (evaluate with --q-min 0 "
                             "to sweep every threshold)")
    out: list[dict[str, Any]] = []
    exact = True
    for r in rows:
        r = dict(r)
        if r.get("outcome") in _EXECUTED and not _quality(r) >= q_min:
            r.update(outcome=ABORTED, success="0", exec_reason="")
        outcomes = [o for o in str(r.get("budget_outcomes", "") or "").split(";") if o]
        if outcomes:
            qs = budget_qualities(r, execute_grasp)
            if qs is None or len(qs) < len(outcomes):
                exact = False
            else:
                r["budget_outcomes"] = ";".join(
                    ABORTED if o in _EXECUTED and not qs[k] >= q_min else o for k, o in enumerate(outcomes))
        out.append(r)
    return out, exact


def sweep_rates(rows: Sequence[dict[str, Any]], run_q_min: float, execute_grasp: str,
                q_mins: Sequence[float]) -> list[tuple[float, Interval, Interval]]:
    """``(q_min, SR, AR)`` with Wilson intervals for every ``q_min >= run_q_min`` (errors left out)."""
    ok = [r for r in rows if r.get("outcome") != "error"]
    out = []
    for q in q_mins:
        if q < run_q_min - 1e-12:
            continue
        new, _ = rethreshold(ok, q, run_q_min, execute_grasp)
        out.append((float(q), wilson(sum(r["outcome"] == "success" for r in new), len(new)),
                    wilson(sum(r["outcome"] == ABORTED for r in new), len(new))))
    return out


def plot_sweep(runs: Sequence[tuple[str, list[dict[str, Any]], float, str]], path: str | Path,
               q_mins: Sequence[float] | None = None) -> None:
    """SR (solid, 95 % band) and AR (dashed) against q_min, one colour per run
    ``(label, rows, run_q_min, execute_grasp)``; PNG at ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    grid = list(q_mins) if q_mins is not None else [float(x) for x in np.round(np.linspace(0.0, 0.98, 50), 4)]
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for k, (label, rows, run_q, rule) in enumerate(runs):
        pts = sweep_rates(rows, run_q, rule, grid)
        if not pts:
            continue
        colour = f"C{k % 10}"
        q = np.array([p[0] for p in pts])
        sr = np.array([[p[1].value, p[1].lo, p[1].hi] for p in pts]) * 100
        ar = np.array([p[2].value for p in pts]) * 100
        ax.plot(q, sr[:, 0], color=colour, label=f"{label}: SR")
        ax.fill_between(q, sr[:, 1], sr[:, 2], color=colour, alpha=0.15, lw=0)
        ax.plot(q, ar, color=colour, ls="--", lw=1, label=f"{label}: aborted")
    ax.set_xlabel("q_min (execute the chosen grasp only if its quality reaches it)")
    ax.set_ylabel("% of episodes (SR with its 95 % Wilson band)")
    ax.set_xlim(min(grid), max(grid))
    ax.set_ylim(0, 100)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="center left")
    ax.set_title("Success and abort rate against the execution threshold", fontsize=10)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def sweep_table(runs: Sequence[tuple[str, list[dict[str, Any]], float, str]], q_mins: Sequence[float]) -> str:
    """Markdown: SR (AR) of every run ``(label, rows, run_q_min, execute_grasp)`` at every q_min
    (``-`` where a q_min is below the run's own)."""
    head = ["Run", "N"] + [f"q_min {q:g}" for q in q_mins]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for label, rows, run_q, rule in runs:
        ok = [r for r in rows if r.get("outcome") != "error"]
        cells = [label, str(len(ok))]
        for q in q_mins:
            if q < run_q - 1e-12:
                cells.append("-")
                continue
            new, _ = rethreshold(ok, q, run_q, rule)
            n = max(len(new), 1)
            sr = sum(r["outcome"] == "success" for r in new) / n
            ar = sum(r["outcome"] == ABORTED for r in new) / n
            cells.append(f"{100 * sr:.1f} % ({100 * ar:.0f} % aborted)")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def q_min_at_abort_rate(runs: Sequence[list[dict[str, Any]]], run_q_min: float, target_ar: float,
                        execute_grasp: str = "latest", step: float = 0.01) -> tuple[float, float]:
    """One abort threshold for several runs (one detector's quality scale): the q_min on the grid
    ``run_q_min, run_q_min + step, ... < 1`` whose abort rate, averaged over ``runs`` (each a
    policy's episodes.csv rows), is closest to ``target_ar`` (the lowest such q_min on a tie).

    A threshold means different things on two networks' quality scales; matching the abort rate
    compares detectors at equal selectivity (what is left to compare is how often the executed
    grasps fail). Returns ``(q_min, mean abort rate there)``."""
    if not runs or not all(runs):
        raise ThresholdError("q_min_at_abort_rate needs at least one run, each with episodes")
    if not 0.0 <= target_ar <= 1.0:
        raise ThresholdError(f"target abort rate {target_ar!r} is not in [0, 1]")
    kept = [[r for r in rows if r.get("outcome") != "error"] for rows in runs]
    best: tuple[float, float, float] | None = None
    n_grid = int(math.floor((1.0 - run_q_min) / step - 1e-9)) + 1
    for k in range(n_grid):
        q = round(run_q_min + k * step, 10)
        ars = []
        for rows in kept:
            new, _ = rethreshold(rows, q, run_q_min, execute_grasp)
            ars.append(sum(r["outcome"] == ABORTED for r in new) / max(len(new), 1))
        ar = sum(ars) / len(ars)
        if best is None or abs(ar - target_ar) < best[0] - 1e-12:
            best = (abs(ar - target_ar), q, ar)
    assert best is not None
    return best[1], best[2]
