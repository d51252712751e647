"""Results of an evaluation folder: ``table.md``, ``table.csv`` and plots, from ``episodes.csv``.

Plots (matplotlib, Agg backend, PNG): ``rates.png`` (SR/FR/AR per policy with Wilson
intervals), ``views.png`` (distribution of the number of views), ``k_views.png`` (k-views SR
and success within k views for k = 1..T_max), ``calibration.png`` (predicted quality of the
executed grasps against their outcomes, :mod:`acevis.eval.loop_calibration`). See
:mod:`acevis.eval.metrics` for definitions.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from acevis.core.figures import save_figure
from acevis.eval.comparisons import failure_table, paired_table
from acevis.eval.loop_calibration import calibration_table, loop_calibration, plot_loop_reliability
from acevis.eval.metrics import Interval, PolicySummary, summarize
from acevis.eval.store import check_against_config, read_rows


@dataclass
class Report:
    """What :func:`write_report` wrote."""

    summaries: list[PolicySummary]
    table_md: Path
    table_csv: Path
    plots: list[Path]
    n_rows: int


def _pct(iv: Interval, ci: bool = True) -> str:
    if iv.is_na:
        return "N/A"
    s = f"{100 * iv.value:.1f} %"
    return f"{s} [{100 * iv.lo:.1f}, {100 * iv.hi:.1f}]" if ci and not math.isnan(iv.lo) else s


def _num(iv: Interval, digits: int = 2) -> str:
    if iv.is_na:
        return "N/A"
    s = f"{iv.value:.{digits}f}"
    return f"{s} [{iv.lo:.{digits}f}, {iv.hi:.{digits}f}]" if not math.isnan(iv.lo) else s


def markdown_table(summaries: Sequence[PolicySummary]) -> str:
    """The Table-1 layout with 95 % intervals in brackets."""
    show_ne = any(s.ne.value > 0 for s in summaries if not s.ne.is_na)
    show_err = any(s.n_error for s in summaries)
    head = ["Policy", "N", "SR", "FR", "AR"] + (["NE"] if show_ne else []) + [
        "#Views", "2-Views SR", "Planning time (s)", "Episode time (s)"] + (["Errors"] if show_err else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for s in summaries:
        cells = [s.policy, str(s.n), _pct(s.sr), _pct(s.fr), _pct(s.ar)] + ([_pct(s.ne)] if show_ne else []) + [
            _num(s.views), _pct(s.sr2), _num(s.planning_time, 3), _num(s.episode_time, 2)
        ] + ([str(s.n_error)] if show_err else [])
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def k_views_table(summaries: Sequence[PolicySummary]) -> str:
    """k-views SR per policy (k = 1..T_max), percent."""
    if not summaries:
        return ""
    t_max = max(len(s.k_views_sr) for s in summaries)
    head = ["Policy"] + [f"k={k}" for k in range(1, t_max + 1)]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * t_max) + "|"]
    for s in summaries:
        lines.append("| " + " | ".join([s.policy] + [_pct(iv, ci=False) for iv in s.k_views_sr]) + " |")
    return "\n".join(lines) + "\n"


def write_table_csv(summaries: Sequence[PolicySummary], path: Path) -> None:
    rows = [s.as_flat() for s in summaries]
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: ("" if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()})


def plot_rates(summaries: Sequence[PolicySummary], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = [s.policy for s in summaries]
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(6.0, 1.1 * len(names) + 2), 4.0))
    for j, (key, label, color) in enumerate((("sr", "SR", "tab:green"), ("fr", "FR", "tab:red"),
                                              ("ar", "AR", "tab:gray"))):
        ivs = [getattr(s, key) for s in summaries]
        v = np.array([iv.value for iv in ivs]) * 100
        err = np.array([[iv.value - iv.lo, iv.hi - iv.value] for iv in ivs]).T * 100
        ax.bar(x + (j - 1) * 0.27, v, 0.27, yerr=np.clip(np.nan_to_num(err), 0, None), capsize=3, label=label, color=color)
    ax.set_xticks(x, names, rotation=20, ha="right")
    ax.set_ylabel("% of episodes (95 % Wilson CI)")
    ax.set_ylim(0, 114)  # room for the legend above the 100 % line
    ax.set_yticks(range(0, 101, 20))
    ax.legend(ncols=3, loc="upper center", frameon=False)
    ax.set_title("Success / failure / abort rate per policy")
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_views(summaries: Sequence[PolicySummary], t_max: int, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ks = np.arange(1, t_max + 1)
    fig, ax = plt.subplots(figsize=(7.0, 4.0))
    w = 0.8 / max(1, len(summaries))
    for j, s in enumerate(summaries):
        frac = np.array([s.views_hist.get(int(k), 0) for k in ks], dtype=float) / max(1, s.n) * 100
        ax.bar(ks - 0.4 + (j + 0.5) * w, frac, w, label=f"{s.policy} (mean {s.views.value:.2f})")
    ax.set_xticks(ks)
    ax.set_xlabel("views taken (initial view included)")
    ax.set_ylabel("% of episodes")
    ax.set_title("Distribution of the number of views")
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def plot_k_views(summaries: Sequence[PolicySummary], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, ax = plt.subplots(figsize=(7.0, 4.5))
    for s in summaries:
        ks = np.arange(1, len(s.k_views_sr) + 1)
        v = np.array([iv.value for iv in s.k_views_sr]) * 100
        lo = np.array([iv.lo for iv in s.k_views_sr]) * 100
        hi = np.array([iv.hi for iv in s.k_views_sr]) * 100
        (line,) = ax.plot(ks, v, marker="o", label=s.policy)
        ax.fill_between(ks, lo, hi, color=line.get_color(), alpha=0.08, lw=0)
        wk = np.array([iv.value for iv in s.within_k]) * 100
        ax.plot(ks, wk, ls=":", color=line.get_color(), alpha=0.8)
    ax.set_xlabel("view budget k (views allowed, initial view included)")
    ax.set_ylabel("success rate (%)")
    ax.set_title("k-views SR (solid, 95 % CI) and success within k views (dotted)")
    ax.set_ylim(0, 100)
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path, dpi=110)
    plt.close(fig)


def _t_max_of(out_dir: Path, rows: list[dict[str, Any]]) -> int:
    cfg = out_dir / "config.json"
    if cfg.exists():
        try:
            return int(json.loads(cfg.read_text())["t_max"])
        except (KeyError, ValueError, TypeError):
            pass
    lens = [len(r.get("budget_outcomes", "").split(";")) for r in rows if r.get("budget_outcomes")]
    return max(lens + [max([int(float(r["n_views"])) for r in rows] or [1])])


PAIRED_REFERENCE = "ace-nbv"
"""The policy every other one is compared with, paired on shared seeds, in ``table.md``."""


def _family_sections(rows: list[dict[str, Any]], scenes: str, order: list[str]) -> str:
    """The per-family sections of an evaluation on hard scenes (:mod:`acevis.eval.families`); ''
    for packed clutter."""
    if not scenes.startswith("hard"):
        return ""
    from acevis.eval.families import family_table, paper_trials_table, time_table

    return ("\n## By scene family (SR [95 % CI] and mean views)\n\n" + family_table(rows, scenes, order)
            + "\n## Time per episode (the paper's Time: the robot's clock plus the measured planning)\n\n"
            + time_table(rows, order)
            + "\n## The paper's protocol: the first 5 instances of each family, beside the paper's real-robot "
              "Table 2\n\n" + paper_trials_table(rows, scenes, 5, order))


def write_report(out_dir: str | Path, order: Sequence[str] | None = None, plots: bool = True,
                 reference: str = PAIRED_REFERENCE) -> Report:
    """Recompute ``table.md``, ``table.csv`` and the plots of ``out_dir`` from its episodes.csv
    (``table.md`` also holds the failure breakdown and, when ``reference`` ran, the paired tests
    of :mod:`acevis.eval.comparisons`)."""
    out_dir = Path(out_dir)
    csv_path = out_dir / "episodes.csv"
    if not csv_path.exists():
        raise FileNotFoundError(f"{csv_path} does not exist: nothing to tabulate")
    rows = read_rows(csv_path)
    t_max = _t_max_of(out_dir, rows)
    single_view = None
    saved: dict[str, Any] = {}
    if (out_dir / "config.json").exists():
        try:
            saved = json.loads((out_dir / "config.json").read_text())
        except ValueError:
            saved = {}
        order = order if order is not None else saved.get("policies")
        single_view = saved.get("single_view_policies")
        check_against_config(rows, csv_path, saved)
    from acevis.eval.families import scene_set_of

    scenes = scene_set_of(saved)
    summaries = summarize(rows, t_max, order, single_view)
    cals = loop_calibration(rows, [s.policy for s in summaries])
    md = out_dir / "table.md"
    md.write_text(
        f"# Evaluation results ({len(rows)} episodes)\n\n"
        "95 % confidence intervals in brackets (Wilson for rates, Student t for means). "
        "2-Views SR = success rate with a budget of 2 views (see acevis/eval/metrics.py).\n\n"
        + markdown_table(summaries)
        + "\n## k-views SR (success rate with a budget of k views)\n\n"
        + k_views_table(summaries)
        + "\n## Why episodes did not succeed (episodes, share of N)\n\n"
        + failure_table(rows, [s.policy for s in summaries])
        + _family_sections(rows, scenes, [s.policy for s in summaries])
        + (f"\n## {reference} against each policy, paired on the same seeds (exact McNemar test)\n\n"
           + paired if (paired := paired_table(rows, reference, [s.policy for s in summaries])) else "")
        + ("\n## Calibration in the loop: predicted quality of the executed grasp against its outcome\n\n"
           "ECE over 10 bins with a 95 % bootstrap interval over seeds; the noise floor is the ECE a perfectly "
           "calibrated predictor would reach by chance on these qualities (95th percentile); see "
           "acevis/eval/loop_calibration.py.\n\n" + calibration_table(cals) if cals else "")
    )
    tc = out_dir / "table.csv"
    write_table_csv(summaries, tc)
    written: list[Path] = []
    if plots and summaries:
        plotters = [("rates.png", lambda p: plot_rates(summaries, p)),
                    ("views.png", lambda p: plot_views(summaries, t_max, p)),
                    ("k_views.png", lambda p: plot_k_views(summaries, p))]
        if cals:
            plotters.append(("calibration.png", lambda p: plot_loop_reliability(cals, p)))
        for name, fn in plotters:
            plot_path = out_dir / name
            fn(plot_path)
            written.append(plot_path)
    return Report(summaries, md, tc, written, len(rows))
