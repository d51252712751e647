"""The paper's metrics (Table 1) with 95 % confidence intervals, from ``episodes.csv`` rows.

Per policy, over its N episodes (rows with outcome 'error' are counted apart, not in N):

- **SR / FR / AR**: fraction of episodes whose grasp succeeded / was executed and failed / was
  never executed because no grasp reached q_min within the view budget (abort). Episodes whose
  chosen grasp the source could not execute (arm cannot reach it) are **NE**; SR+FR+AR+NE = 1.
  Intervals: Wilson score intervals.
- **#Views**: mean number of views per episode, the initial view included (1.00 for the single
  view baselines). Means carry Student-t 95 % intervals.
- **k-views SR** (k = 1..T_max): the success rate the policy would have with a view budget of
  k views, i.e. the fraction of episodes that succeed when the loop is run with T_max = k. An
  episode that stopped after j <= k views has its own outcome; one that went on past view k
  would have stopped there and executed the best grasp of view k (if its quality reached
  q_min, else aborted): that grasp is executed on a fresh reset of the same scene (the *budget
  trials* of :mod:`acevis.eval.worker`), so the number is exact, not an estimate. k = T_max is
  SR itself.
- **2-Views SR**: k-views SR at k = 2 (one new observation allowed), the paper's column. N/A
  for single-view policies, as in the paper: those a policy declares (``single_view = True``,
  or the names in :data:`SINGLE_VIEW_POLICIES`), or, without that information, those whose
  every episode took one view and that declined a second one at least once (``policy_done``).
- **success within k views** (plotted beside it): the fraction of episodes that succeeded and
  used at most k views. It is a lower bound on k-views SR. It is *not* the paper's 2-Views SR:
  Breyer's 4.31 mean views with 77 % 2-Views SR cannot both hold under this definition with
  T_max = 8.
- **planning time**: mean seconds per episode in grasp detection + view planning;
  **episode time**: mean seconds per episode (reset, observations, planning, grasp execution).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

SINGLE_VIEW_POLICIES = frozenset({"initial-view", "top-view"})
"""Policies that never take a second view (2-Views SR is N/A for them)."""

Z95 = 1.959963984540054
"""Two-sided 95 % standard normal quantile."""


@dataclass(frozen=True)
class Interval:
    """A point estimate with its 95 % confidence interval (NaN where undefined)."""

    value: float
    lo: float
    hi: float

    @staticmethod
    def na() -> Interval:
        return Interval(math.nan, math.nan, math.nan)

    @property
    def is_na(self) -> bool:
        return math.isnan(self.value)


def mcnemar_exact(b: int, c: int) -> float:
    """Two-sided exact McNemar p-value for ``b`` vs ``c`` discordant pairs."""
    n = b + c
    if n == 0:
        return 1.0
    k = min(b, c)
    tail = sum(math.comb(n, i) for i in range(k + 1)) / 2.0**n
    return min(1.0, 2.0 * tail)


def wilson(k: int, n: int, z: float = Z95) -> Interval:
    """Wilson score interval for ``k`` successes out of ``n`` trials."""
    if n <= 0:
        return Interval.na()
    p = k / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    # clamped so that the interval holds p exactly (at p = 0 or 1 rounding can put a bound past it)
    return Interval(p, min(p, max(0.0, centre - half)), max(p, min(1.0, centre + half)))


def mean_t(x: Sequence[float] | np.ndarray) -> Interval:
    """Mean with a Student-t 95 % interval (the interval is NaN for fewer than 2 values)."""
    a = np.asarray([v for v in x if v is not None and not math.isnan(v)], dtype=np.float64)
    if len(a) == 0:
        return Interval.na()
    m = float(a.mean())
    if len(a) < 2:
        return Interval(m, math.nan, math.nan)
    from scipy.special import stdtrit  # the Student-t quantile (scipy.stats costs seconds to import)

    half = float(stdtrit(len(a) - 1, 0.975)) * float(a.std(ddof=1)) / math.sqrt(len(a))
    return Interval(m, m - half, m + half)


@dataclass
class PolicySummary:
    """Table-1 numbers of one policy (rates in [0, 1])."""

    policy: str
    n: int
    n_error: int
    sr: Interval
    fr: Interval
    ar: Interval
    ne: Interval
    views: Interval
    sr2: Interval
    planning_time: Interval
    episode_time: Interval
    k_views_sr: list[Interval] = field(default_factory=list)
    """k-views SR for k = 1..T_max (index k - 1)."""
    within_k: list[Interval] = field(default_factory=list)
    """Success within k views for k = 1..T_max."""
    views_hist: dict[int, int] = field(default_factory=dict)
    """Number of views -> episodes."""
    single_view: bool = False

    def as_flat(self) -> dict[str, Any]:
        """One row for table.csv."""
        out: dict[str, Any] = {"policy": self.policy, "n": self.n, "errors": self.n_error}
        for key in ("sr", "fr", "ar", "ne", "views", "sr2", "planning_time", "episode_time"):
            iv: Interval = getattr(self, key)
            out[key], out[f"{key}_lo"], out[f"{key}_hi"] = iv.value, iv.lo, iv.hi
        for k, iv in enumerate(self.k_views_sr, start=1):
            out[f"sr_k{k}"] = iv.value
        return out


def _f(row: dict[str, Any], key: str) -> float:
    v = row.get(key, "")
    try:
        return float(v) if v not in ("", None) else math.nan
    except ValueError:
        return math.nan


def summarize_policy(policy: str, rows: Iterable[dict[str, Any]], t_max: int,
                     single_view: bool | None = None) -> PolicySummary:
    """Metrics of one policy's rows (dicts as read from episodes.csv; strings or numbers).

    ``single_view``: whether the policy only ever takes one view (2-Views SR N/A); None = decide
    from the rows (see the module docstring)."""
    rows = list(rows)
    ok = [r for r in rows if r["outcome"] != "error"]
    n = len(ok)
    outcomes = [r["outcome"] for r in ok]
    views = [int(float(r["n_views"])) for r in ok]
    budgets: list[list[str]] = []
    for r in ok:
        b = r.get("budget_outcomes", "")
        b = b.split(";") if isinstance(b, str) and b else list(b or [])
        if len(b) < t_max:  # no budget trials recorded: the episode's own outcome once it stopped
            b = b + [r["outcome"]] * (t_max - len(b))
        budgets.append(b[:t_max])
    k_sr = [wilson(sum(1 for b in budgets if b[k - 1] == "success"), n) for k in range(1, t_max + 1)]
    within = [
        wilson(sum(1 for o, v in zip(outcomes, views, strict=True) if o == "success" and v <= k), n) for k in range(1, t_max + 1)
    ]
    stops = [r.get("stop_reason", "") for r in ok]
    single = (n > 0 and all(v == 1 for v in views) and "policy_done" in stops) if single_view is None \
        else bool(single_view)
    sr2 = Interval.na() if (single or t_max < 2 or n == 0) else k_sr[1]
    hist: dict[int, int] = {}
    for v in views:
        hist[v] = hist.get(v, 0) + 1
    return PolicySummary(
        policy=policy,
        n=n,
        n_error=len(rows) - n,
        sr=wilson(outcomes.count("success"), n),
        fr=wilson(outcomes.count("failure"), n),
        ar=wilson(outcomes.count("aborted"), n),
        ne=wilson(outcomes.count("not_executable"), n),
        views=mean_t(views),
        sr2=sr2,
        planning_time=mean_t([_f(r, "planning_time") for r in ok]),
        episode_time=mean_t([_f(r, "episode_time") for r in ok]),
        k_views_sr=k_sr,
        within_k=within,
        views_hist=dict(sorted(hist.items())),
        single_view=single,
    )


def summarize(rows: Iterable[dict[str, Any]], t_max: int, order: Sequence[str] | None = None,
              single_view: Iterable[str] | None = None) -> list[PolicySummary]:
    """Per-policy summaries, in ``order`` (then any other policy in first-seen order).

    ``single_view``: names of single-view policies (None: :data:`SINGLE_VIEW_POLICIES` for those
    names, the data rule for the others)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        by.setdefault(r["policy"], []).append(r)
    names = [p for p in (order or []) if p in by] + [p for p in by if p not in (order or [])]
    sv = set(single_view) if single_view is not None else None

    def is_single(p: str) -> bool | None:
        if sv is not None:
            return p in sv
        return True if p in SINGLE_VIEW_POLICIES else None

    return [summarize_policy(p, by[p], t_max, is_single(p)) for p in names]
