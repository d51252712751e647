"""Per-family results of an evaluation on the hard scene families (``SimConfig.scenes`` ``hard`` or
``hard:FAMILY``, :mod:`acevis.sim.hard_scenes`): each episode's family follows from its seed, so
these tables are read off ``episodes.csv`` alone.

- :func:`family_table`: SR (Wilson 95 %) and mean views per policy and family;
- :func:`paper_trials_table`: the paper's Table 2 protocol, the first ``trials`` instances of each
  family (5 in the paper), as "successes / trials" with views, beside the paper's real-robot row.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from acevis.eval.metrics import wilson
from acevis.sim.hard_scenes import FAMILIES, family_of

PAPER_TABLE2: dict[str, list[tuple[int, int, int, float, float]]] = {
    # the paper's Table 2 (real robot): per scene 1..5, (SR, FR, AR of 5 trials, #Views, Time/s)
    "top-view": [(0, 3, 2, 1.0, 18.3), (1, 2, 2, 1.0, 18.0), (2, 2, 1, 1.0, 16.5), (0, 0, 5, 1.0, 19.1),
                 (3, 2, 0, 1.0, 15.3)],
    "fixed-traj": [(3, 2, 0, 4.0, 29.4), (3, 1, 1, 4.0, 30.5), (4, 1, 0, 4.0, 29.8), (2, 3, 0, 4.0, 30.5),
                   (4, 1, 0, 4.0, 29.7)],
    "giga-nbv": [(3, 1, 1, 5.4, 32.1), (4, 1, 0, 3.6, 31.8), (4, 0, 1, 3.8, 30.2), (3, 1, 1, 5.0, 28.6),
                 (4, 1, 0, 1.8, 23.5)],
    "breyer-ig": [(4, 0, 1, 4.8, 24.7), (3, 0, 2, 5.2, 25.9), (3, 2, 0, 4.8, 23.0), (2, 1, 2, 4.4, 23.2),
                  (4, 1, 0, 3.0, 21.7)],
    "ace-nbv": [(3, 2, 0, 3.4, 23.1), (4, 1, 0, 3.0, 22.2), (5, 0, 0, 3.2, 24.7), (3, 2, 0, 2.8, 23.7),
                (5, 0, 0, 2.6, 20.8)],
}
"""The paper's Table 2 (real robot, 5 arranged scenes x 5 trials; its top-down, fixed-traj., GIGA,
Breyer's and Ours rows under our policy names), copied from ``ace-nbv.tex``."""


def paper_totals(policy: str) -> tuple[int, int, int, float, float] | None:
    """(SR, FR, AR of 25, mean #Views, mean Time/s) over the paper's five scenes, None if absent."""
    rows = PAPER_TABLE2.get(policy)
    if rows is None:
        return None
    n = len(rows)
    return (sum(r[0] for r in rows), sum(r[1] for r in rows), sum(r[2] for r in rows),
            sum(r[3] for r in rows) / n, sum(r[4] for r in rows) / n)


def scene_set_of(config: dict[str, Any]) -> str:
    """The scene set an evaluation ran on, from its ``config.json`` (``packed`` when it names none)."""
    return str(((config.get("identity") or {}).get("source_config") or {}).get("scenes") or "packed")


def _policies(rows: Sequence[dict[str, Any]], order: Sequence[str] | None) -> list[str]:
    seen = list(dict.fromkeys(str(r["policy"]) for r in rows))
    return [p for p in (order or []) if p in seen] + [p for p in seen if p not in (order or [])]


def rows_by_family(rows: Sequence[dict[str, Any]], scenes: str) -> dict[str, list[dict[str, Any]]]:
    """``rows`` (errors excluded) grouped by the hard family of their seed, in :data:`FAMILIES` order."""
    out: dict[str, list[dict[str, Any]]] = {f: [] for f in FAMILIES}
    for r in rows:
        if r.get("outcome") == "error":
            continue
        fam = family_of(scenes, int(r["seed"]))
        if fam is not None:
            out[fam].append(r)
    return {f: v for f, v in out.items() if v}


def _views(rows: Sequence[dict[str, Any]]) -> float:
    v = [int(r["n_views"]) for r in rows]
    return sum(v) / len(v) if v else float("nan")


def episode_seconds(row: dict[str, Any]) -> float | None:
    """The paper's Time of one episode: the source's clock (the arm's motion between views at its
    nominal speed, the pictures, the grasp's simulated execution) plus the measured planning
    (grasp detection and view planning); None when the row has no robot time."""
    robot, plan = row.get("robot_time"), row.get("planning_time")
    if robot in (None, "") or plan in (None, ""):
        return None
    return float(robot) + float(plan)


def _seconds(rows: Sequence[dict[str, Any]]) -> float:
    t = [x for x in (episode_seconds(r) for r in rows) if x is not None]
    return sum(t) / len(t) if t else float("nan")


def time_table(rows: Sequence[dict[str, Any]], order: Sequence[str] | None = None) -> str:
    """Markdown: per policy, the mean Time per episode (robot clock + planning) with a t interval,
    and its two parts."""
    from acevis.eval.metrics import mean_t

    lines = ["| policy | Time/s per episode | robot clock/s (motion, pictures, execution) | planning/s |",
             "|---|---:|---:|---:|"]
    for p in _policies(rows, order):
        mine = [r for r in rows if r["policy"] == p and r.get("outcome") != "error"]
        tot = mean_t([x for x in (episode_seconds(r) for r in mine) if x is not None])
        robot = mean_t([float(r["robot_time"]) for r in mine if r.get("robot_time") not in (None, "")])
        plan = mean_t([float(r["planning_time"]) for r in mine if r.get("planning_time") not in (None, "")])
        if tot.is_na:
            continue
        lines.append(f"| {p} | {tot.value:.2f} [{tot.lo:.2f}, {tot.hi:.2f}] | {robot.value:.2f} | {plan.value:.2f} |")
    return "\n".join(lines) + "\n" if len(lines) > 2 else ""


def family_table(rows: Sequence[dict[str, Any]], scenes: str, order: Sequence[str] | None = None) -> str:
    """Markdown: one row per policy, one column per family (SR [95 % CI], mean views), and all."""
    fams = rows_by_family(rows, scenes)
    if not fams:
        return ""
    head = "| policy | " + " | ".join(f"{f} SR (views)" for f in fams) + " | all SR (views) |"
    lines = [head, "|---|" + "---:|" * (len(fams) + 1)]
    for p in _policies(rows, order):
        cells = []
        for group in [*fams.values(), [r for v in fams.values() for r in v]]:
            mine = [r for r in group if r["policy"] == p]
            k = sum(1 for r in mine if r["outcome"] == "success")
            iv = wilson(k, len(mine))
            cells.append(f"{100 * iv.value:.0f} % [{100 * iv.lo:.0f}, {100 * iv.hi:.0f}] ({_views(mine):.2f})"
                         if mine else "N/A")
        lines.append(f"| {p} | " + " | ".join(cells) + " |")
    n = {f: len({r['seed'] for r in v}) for f, v in fams.items()}
    return "\n".join(lines) + "\n\nInstances per family: " + ", ".join(f"{f} {k}" for f, k in n.items()) + ".\n"


def paper_trials_table(rows: Sequence[dict[str, Any]], scenes: str, trials: int = 5,
                       order: Sequence[str] | None = None) -> str:
    """Markdown: the first ``trials`` instances (lowest seeds) of each family, successes out of
    ``trials x families`` per policy with mean views, and the paper's real-robot Table 2 beside."""
    fams = rows_by_family(rows, scenes)
    if not fams:
        return ""
    first = {f: sorted({int(r["seed"]) for r in v})[:trials] for f, v in fams.items()}
    keep = {s for seeds in first.values() for s in seeds}
    lines = ["| policy | " + " | ".join(fams) + " | all | views | Time/s | paper SR (real robot) | paper views "
             "| paper Time/s |", "|---|" + "---:|" * (len(fams) + 6)]
    for p in _policies(rows, order):
        mine = [r for r in rows if r["policy"] == p and r.get("outcome") != "error" and int(r["seed"]) in keep]
        per = []
        for f in fams:
            rf = [r for r in mine if int(r["seed"]) in first[f]]
            per.append(f"{sum(r['outcome'] == 'success' for r in rf)}/{len(rf)}")
        k = sum(1 for r in mine if r["outcome"] == "success")
        paper = paper_totals(p)
        lines.append(f"| {p} | " + " | ".join(per) + f" | {k}/{len(mine)} | {_views(mine):.2f} | {_seconds(mine):.1f} | "
                     + (f"{paper[0]}/25 | {paper[3]:.2f} | {paper[4]:.1f}" if paper else "- | - | -") + " |")
    return "\n".join(lines) + "\n"


__all__ = ["PAPER_TABLE2", "episode_seconds", "scene_set_of", "family_table", "paper_totals", "paper_trials_table",
           "rows_by_family", "time_table"]
