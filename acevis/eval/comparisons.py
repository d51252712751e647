"""Between-policy comparisons of an evaluation folder: paired tests on shared seeds and the
breakdown of why episodes did not succeed.

Every policy of an ``acevis eval`` run sees the same seeded scenes, so two policies are compared
*paired*: on the seeds both ran, count the scenes only one of them solved (``b``: the reference
only, ``c``: the other only). The exact McNemar test asks whether ``b`` and ``c`` differ more than
a fair coin would make them (two-sided binomial test of ``b`` out of ``b + c`` at 1/2); it is far
more sensitive than comparing the two success rates' intervals, because the scenes both solve or
both fail carry no information about the difference.

Failure categories (from ``outcome`` and the execution's ``exec_reason`` column):

- **aborted**: no grasp reached q_min within the view budget; nothing was executed;
- **failed in physics**: a grasp was executed and the target did not come up (fingers closed on
  nothing, slipped, or the hand collided on the way in);
- **lifted wrong object**: the hand came up with another object;
- **unreachable**: the arm could not reach the chosen grasp (IK), or the source cannot execute;
- **error**: the episode raised (see the row's ``error``).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

from acevis.eval.metrics import mcnemar_exact

FAILURE_CATEGORIES: tuple[str, ...] = ("aborted", "failed in physics", "lifted wrong object", "unreachable", "error")
"""The columns of :func:`failure_table`, in order."""

_PHYSICS_REASONS = frozenset({"closed_empty", "slipped", "collision_pregrasp"})


def failure_category(row: dict[str, Any]) -> str | None:
    """The category of one episodes.csv row (None for a success)."""
    outcome = row.get("outcome", "")
    reason = row.get("exec_reason", "") or ""
    if outcome == "success":
        return None
    if outcome == "error":
        return "error"
    if outcome == "aborted":
        return "aborted"
    if outcome == "not_executable" or reason == "ik_unreachable":
        return "unreachable"
    if reason == "lifted_other":
        return "lifted wrong object"
    return "failed in physics" if reason in _PHYSICS_REASONS or outcome == "failure" else "error"


def failure_counts(rows: Iterable[dict[str, Any]]) -> dict[str, dict[str, int]]:
    """``{policy: {category: episodes}}`` over all non-success rows (categories always present)."""
    out: dict[str, dict[str, int]] = {}
    for r in rows:
        counts = out.setdefault(str(r["policy"]), dict.fromkeys(FAILURE_CATEGORIES, 0) | {"n": 0})
        counts["n"] += 1
        cat = failure_category(r)
        if cat is not None:
            counts[cat] += 1
    return out


def failure_table(rows: Iterable[dict[str, Any]], order: Sequence[str] | None = None) -> str:
    """Markdown: per policy, the share of its episodes in each failure category."""
    counts = failure_counts(rows)
    names = [p for p in (order or []) if p in counts] + [p for p in counts if p not in (order or [])]
    head = ["Policy", "N", *FAILURE_CATEGORIES]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] + ["---:"] * (len(head) - 1)) + "|"]
    for p in names:
        c = counts[p]
        cells = [p, str(c["n"])] + [f"{c[k]} ({100 * c[k] / c['n']:.1f} %)" if c["n"] else "0" for k in FAILURE_CATEGORIES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class PairedComparison:
    """Success of ``reference`` vs ``other`` on the seeds both ran (errors excluded)."""

    reference: str
    other: str
    n: int
    """Seeds both policies ran."""
    both: int
    reference_only: int
    """b: scenes only the reference solved."""
    other_only: int
    """c: scenes only the other policy solved."""
    neither: int
    p_value: float
    """Exact two-sided McNemar p (1.0 when b + c = 0)."""

    @property
    def sr_difference(self) -> float:
        """SR(reference) - SR(other) on the shared seeds."""
        return (self.reference_only - self.other_only) / self.n if self.n else math.nan


def _success_by_seed(rows: Iterable[dict[str, Any]], policy: str) -> dict[str, bool]:
    return {str(r["seed"]): r["outcome"] == "success" for r in rows
            if str(r["policy"]) == policy and r.get("outcome") != "error"}


def paired_comparison(rows: Sequence[dict[str, Any]], reference: str, other: str) -> PairedComparison:
    """The paired counts and exact McNemar p of ``reference`` vs ``other``."""
    a, o = _success_by_seed(rows, reference), _success_by_seed(rows, other)
    shared = sorted(set(a) & set(o))
    both = sum(1 for s in shared if a[s] and o[s])
    b = sum(1 for s in shared if a[s] and not o[s])
    c = sum(1 for s in shared if o[s] and not a[s])
    return PairedComparison(reference, other, len(shared), both, b, c, len(shared) - both - b - c, mcnemar_exact(b, c))


def paired_table(rows: Sequence[dict[str, Any]], reference: str, order: Sequence[str] | None = None) -> str:
    """Markdown: ``reference`` against every other policy of ``rows`` ('' if reference absent)."""
    policies = list(dict.fromkeys(str(r["policy"]) for r in rows))
    if reference not in policies:
        return ""
    names = [p for p in (order or []) if p in policies] + [p for p in policies if p not in (order or [])]
    lines = [f"| {reference} vs | shared seeds | both solved | only {reference} | only other | neither "
             "| SR difference | McNemar p |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for p in names:
        if p == reference:
            continue
        cmp = paired_comparison(rows, reference, p)
        diff = f"{100 * cmp.sr_difference:+.1f} pp" if cmp.n else "N/A"
        lines.append(f"| {p} | {cmp.n} | {cmp.both} | {cmp.reference_only} | {cmp.other_only} | {cmp.neither} "
                     f"| {diff} | {cmp.p_value:.3g} |")
    return "\n".join(lines) + "\n"
