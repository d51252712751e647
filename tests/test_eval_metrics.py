"""Table-1 arithmetic on a hand-made episodes.csv: rates, k-views SR, intervals, table and plots."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from acevis.eval.metrics import mean_t, summarize, wilson
from acevis.eval.report import write_report
from acevis.eval.store import COLUMNS, EpisodeStore, read_rows

T_MAX = 8
S, F, A = "success", "failure", "aborted"


def budgets(*first: str, rest: str) -> list[str]:
    """Budget outcomes for k = 1..8: the given first ones, then ``rest``."""
    return list(first) + [rest] * (T_MAX - len(first))


# policy "a": 10 episodes (+1 error row) -- SR 7/10, FR 2/10, AR 1/10, #Views 3.4
A_ROWS = [  # (n_views, outcome, stop, budget outcomes k=1..8)
    (1, S, "quality_reached", budgets(rest=S)),
    (1, S, "quality_reached", budgets(rest=S)),
    (2, S, "quality_reached", budgets(A, rest=S)),
    (2, S, "quality_reached", budgets(F, rest=S)),
    (2, S, "quality_reached", budgets(A, rest=S)),
    (3, S, "quality_reached", budgets(A, S, rest=S)),
    (3, S, "quality_reached", budgets(A, A, rest=S)),
    (4, F, "quality_reached", budgets(A, F, A, rest=F)),
    (8, F, "max_views", budgets(A, A, A, A, A, A, A, rest=F)),
    (8, A, "max_views", budgets(rest=A)),
]
# policy "b": a single-view policy, 4 episodes: 2 success, 1 failure, 1 abort
B_ROWS = [(1, S, "policy_done", budgets(rest=S)), (1, S, "quality_reached", budgets(rest=S)),
          (1, F, "policy_done", budgets(rest=F)), (1, A, "policy_done", budgets(rest=A))]


def write_csv(path, with_error: bool = True) -> None:
    with EpisodeStore(path) as st:
        for i, (v, o, stop, b) in enumerate(A_ROWS):
            st.append({"policy": "a", "seed": 100 + i, "episode": i, "outcome": o, "success": o == S, "n_views": v,
                       "stop_reason": stop, "planning_time": 0.1, "episode_time": 1.0 + i, "budget_outcomes": b})
        if with_error:
            st.append({"policy": "a", "seed": 110, "episode": 10, "outcome": "error", "success": 0, "n_views": 0,
                       "error": "RuntimeError: boom"})
        for i, (v, o, stop, b) in enumerate(B_ROWS):
            st.append({"policy": "b", "seed": 100 + i, "episode": i, "outcome": o, "success": o == S, "n_views": v,
                       "stop_reason": stop, "planning_time": float(i + 1), "episode_time": 2.0, "budget_outcomes": b})


def test_wilson_and_t_intervals_match_hand_computed_values():
    w = wilson(7, 10)
    assert (w.value, round(w.lo, 6), round(w.hi, 6)) == (0.7, 0.396778, 0.892209)
    w0 = wilson(0, 4)  # upper bound z^2 / (n + z^2)
    assert w0.lo == 0.0 and w0.hi == pytest.approx(1.959964**2 / (4 + 1.959964**2), abs=1e-6)
    assert wilson(4, 4).hi == 1.0 and wilson(4, 4).lo == pytest.approx(1 - w0.hi, abs=1e-12)
    m = mean_t([1, 1, 2, 2, 2, 3, 3, 4, 8, 8])  # sd = sqrt(60.4 / 9), t(0.975, 9) = 2.262157
    half = 2.2621571628 * math.sqrt(60.4 / 9) / math.sqrt(10)
    assert m.value == pytest.approx(3.4) and m.lo == pytest.approx(3.4 - half, abs=1e-9)
    assert math.isnan(wilson(0, 0).value) and math.isnan(mean_t([5.0]).lo)


def test_summary_of_the_hand_made_csv(tmp_path):
    path = tmp_path / "episodes.csv"
    write_csv(path)
    rows = read_rows(path)
    a, b = summarize(rows, T_MAX, order=["a", "b"], single_view=["b"])
    assert (a.n, a.n_error) == (10, 1)
    assert (a.sr.value, a.fr.value, a.ar.value, a.ne.value) == (0.7, 0.2, 0.1, 0.0)
    assert (round(a.sr.lo, 6), round(a.sr.hi, 6)) == (0.396778, 0.892209)
    assert (round(a.fr.lo, 6), round(a.fr.hi, 6)) == (0.056682, 0.509838)
    assert (round(a.ar.lo, 6), round(a.ar.hi, 6)) == (0.017876, 0.404150)
    assert a.views.value == pytest.approx(3.4)
    assert (round(a.views.lo, 6), round(a.views.hi, 6)) == (1.54681, 5.25319)
    # k-views SR (budget k): k=1 rows 1-2; k=2 rows 1-5 and row 6; k>=3 all seven successes
    np.testing.assert_allclose([iv.value for iv in a.k_views_sr], [0.2, 0.6, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7])
    # success using at most k views: a lower bound of the above
    np.testing.assert_allclose([iv.value for iv in a.within_k], [0.2, 0.5, 0.7, 0.7, 0.7, 0.7, 0.7, 0.7])
    assert a.sr2.value == 0.6 and (round(a.sr2.lo, 6), round(a.sr2.hi, 6)) == (0.312674, 0.831820)
    assert a.k_views_sr[-1] == a.sr  # the full budget is SR itself
    assert a.planning_time.value == pytest.approx(0.1) and a.planning_time.hi == pytest.approx(0.1)
    assert a.episode_time.value == pytest.approx(5.5)  # 1..10
    assert a.views_hist == {1: 2, 2: 3, 3: 2, 4: 1, 8: 2}

    assert b.n == 4 and (b.sr.value, b.fr.value, b.ar.value) == (0.5, 0.25, 0.25)
    assert (round(b.sr.lo, 6), round(b.sr.hi, 6)) == (0.150039, 0.849961)
    assert b.views.value == 1.0 and b.sr2.is_na and b.single_view
    assert b.planning_time.value == 2.5
    assert (round(b.planning_time.lo, 6), round(b.planning_time.hi, 6)) == (0.44574, 4.55426)


def test_single_view_rule_without_declaration(tmp_path):
    path = tmp_path / "episodes.csv"
    write_csv(path)
    a, b = summarize(read_rows(path), T_MAX, order=["a", "b"])  # no list given: data rule for a and b
    assert b.single_view and b.sr2.is_na  # one view each, declined a second one
    assert not a.single_view and a.sr2.value == 0.6


def test_table_and_plots_are_written_and_readable(tmp_path):
    write_csv(tmp_path / "episodes.csv")
    rep = write_report(tmp_path, order=["a", "b"])
    md = rep.table_md.read_text()
    assert "| a | 10 | 70.0 % [39.7, 89.2] | 20.0 % [5.7, 51.0] | 10.0 % [1.8, 40.4] |" in md
    assert "3.40 [1.55, 5.25] | 60.0 % [31.3, 83.2]" in md
    line_b = next(line for line in md.splitlines() if line.startswith("| b |"))
    assert "N/A" in line_b and "50.0 % [15.0, 85.0]" in line_b
    header = next(line for line in md.splitlines() if line.startswith("| Policy |"))
    assert header.endswith("| Errors |")  # the error row is reported apart
    line_a = next(line for line in md.splitlines() if line.startswith("| a |"))
    assert line_a.endswith("| 1 |")
    with rep.table_csv.open() as f:
        table = {r["policy"]: r for r in csv.DictReader(f)}
    assert float(table["a"]["sr"]) == 0.7 and float(table["a"]["sr2_lo"]) == pytest.approx(0.312674, abs=1e-6)
    assert table["b"]["sr2"] == "" and int(table["a"]["errors"]) == 1
    assert float(table["a"]["sr_k1"]) == pytest.approx(0.2)
    import matplotlib.image as mpimg

    assert {p.name for p in rep.plots} == {"rates.png", "views.png", "k_views.png"}
    for p in rep.plots:
        img = mpimg.imread(p)
        assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 300
        assert float(np.std(img[..., :3])) > 0.01  # not a blank canvas


def test_table_only_cli_recomputes_from_the_csv(tmp_path, capsys):
    from acevis.cli import main

    write_csv(tmp_path / "episodes.csv", with_error=False)
    assert main(["eval", "--table-only", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "70.0 % [39.7, 89.2]" in out and (tmp_path / "k_views.png").exists()
    assert main(["eval", "--table-only", str(tmp_path / "nope")]) == 2


def test_store_cuts_a_torn_last_row_and_rejects_foreign_csv(tmp_path):
    path = tmp_path / "episodes.csv"
    write_csv(path, with_error=False)
    with path.open("a") as f:
        f.write("a,999,99,succ")  # a row torn by a kill
    assert len(read_rows(path)) == 14
    with EpisodeStore(path) as st:
        st.append({"policy": "a", "seed": 200, "outcome": "success", "n_views": 1})
    rows = read_rows(path)
    assert len(rows) == 15 and rows[-1]["seed"] == "200" and all(r["seed"] != "999" for r in rows)
    other = tmp_path / "other.csv"
    other.write_text("x,y\n1,2\n")
    from acevis.eval.store import EpisodeStoreError

    with pytest.raises(EpisodeStoreError, match="columns"):
        EpisodeStore(other)
    with pytest.raises(EpisodeStoreError, match="not an acevis episodes.csv"):
        read_rows(other)
    assert list(COLUMNS)[:3] == ["policy", "seed", "episode"]
