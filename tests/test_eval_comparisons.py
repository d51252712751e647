"""Paired tests and failure breakdown of an evaluation folder (acevis.eval.comparisons)."""

from __future__ import annotations

import math

import pytest

from acevis.eval.comparisons import (
    failure_category,
    failure_counts,
    failure_table,
    mcnemar_exact,
    paired_comparison,
    paired_table,
)
from acevis.eval.report import write_report
from acevis.eval.store import COLUMNS, EpisodeStore


def test_mcnemar_exact_matches_the_binomial_tail():
    assert mcnemar_exact(6, 1) == pytest.approx(0.125)  # 2 * (1 + 7) / 128
    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(3, 3) == 1.0
    assert mcnemar_exact(10, 0) == pytest.approx(2 / 1024)
    assert mcnemar_exact(0, 10) == mcnemar_exact(10, 0)
    # 16 vs 4: the classical exact value
    assert mcnemar_exact(16, 4) == pytest.approx(2 * sum(math.comb(20, i) for i in range(5)) / 2**20)


def _row(policy, seed, outcome, reason=""):
    return {"policy": policy, "seed": seed, "outcome": outcome, "exec_reason": reason, "n_views": 1}


def test_failure_categories_follow_outcome_and_execution_reason():
    assert failure_category(_row("a", 0, "success", "success")) is None
    assert failure_category(_row("a", 0, "aborted")) == "aborted"
    assert failure_category(_row("a", 0, "failure", "slipped")) == "failed in physics"
    assert failure_category(_row("a", 0, "failure", "closed_empty")) == "failed in physics"
    assert failure_category(_row("a", 0, "failure", "lifted_other")) == "lifted wrong object"
    assert failure_category(_row("a", 0, "failure", "ik_unreachable")) == "unreachable"
    assert failure_category(_row("a", 0, "not_executable")) == "unreachable"
    assert failure_category(_row("a", 0, "error")) == "error"
    rows = [_row("a", 0, "success"), _row("a", 1, "aborted"), _row("a", 2, "failure", "lifted_other"),
            _row("b", 0, "failure", "slipped")]
    c = failure_counts(rows)
    assert c["a"]["n"] == 3 and c["a"]["aborted"] == 1 and c["a"]["lifted wrong object"] == 1
    assert c["b"]["failed in physics"] == 1 and c["b"]["aborted"] == 0
    assert "| a | 3 | 1 (33.3 %) | 0 (0.0 %) | 1 (33.3 %) |" in failure_table(rows)


def test_paired_comparison_counts_only_shared_seeds():
    ref = [_row("ace", s, "success" if s < 7 else "failure", "slipped") for s in range(10)]
    other = [_row("top", s, "success" if s in (0, 1, 7) else "aborted") for s in range(9)]  # seed 9 missing
    other.append(_row("top", 9, "error"))
    cmp = paired_comparison(ref + other, "ace", "top")
    assert (cmp.n, cmp.both, cmp.reference_only, cmp.other_only, cmp.neither) == (9, 2, 5, 1, 1)
    assert cmp.p_value == pytest.approx(mcnemar_exact(5, 1))
    assert cmp.sr_difference == pytest.approx(4 / 9)
    table = paired_table(ref + other, "ace")
    assert "| top | 9 | 2 | 5 | 1 | 1 | +44.4 pp | 0.219 |" in table
    assert paired_table(other, "ace") == ""


def test_report_writes_the_breakdown_and_the_paired_tests(tmp_path):
    assert "exec_reason" in COLUMNS
    with EpisodeStore(tmp_path / "episodes.csv") as store:
        for s in range(6):
            store.append({"policy": "ace-nbv", "seed": s, "episode": s, "outcome": "success" if s < 5 else "aborted",
                          "success": s < 5, "n_views": 2, "exec_reason": "success" if s < 5 else ""})
            store.append({"policy": "top-view", "seed": s, "episode": s, "outcome": "success" if s < 2 else "failure",
                          "success": s < 2, "n_views": 1, "exec_reason": "success" if s < 2 else "lifted_other"})
    write_report(tmp_path, plots=False)
    md = (tmp_path / "table.md").read_text()
    assert "## Why episodes did not succeed" in md
    assert "| top-view | 6 | 0 (0.0 %) | 0 (0.0 %) | 4 (66.7 %) |" in md
    assert "| top-view | 6 | 2 | 3 | 0 | 1 | +50.0 pp | 0.25 |" in md
