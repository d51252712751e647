"""Re-reading runs at a higher q_min (exact against real re-runs) and `acevis compare` across folders."""

from __future__ import annotations

import csv
import json
import shutil

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_eval_fixtures import SeededSource, fading_policy_factory, low_quality_policy_factory

from acevis.cli import main as cli_main
from acevis.core.loop import LoopConfig
from acevis.eval import EvalConfig, evaluate
from acevis.eval.runs import load_runs, paired_rows
from acevis.eval.store import read_rows
from acevis.eval.thresholds import ThresholdError, budget_qualities, rethreshold


def _eval(out, q_min, execute_grasp="latest", factory=low_quality_policy_factory, episodes=6, policies=("fixed-traj",),
          seed_base=1000000):
    loop = LoopConfig(t_max=4, q_min=q_min, execute_grasp=execute_grasp)
    c = EvalConfig(policies=list(policies), episodes=episodes, workers=0, loop=loop, seed_base=seed_base,
                   source="test_eval_fixtures:SeededSource")
    evaluate(c, out, source_factory=SeededSource, policy_factory=factory, progress=False, report=False)
    return read_rows(out / "episodes.csv")


def _by_seed(rows):
    return {r["seed"]: r for r in rows}


@pytest.mark.parametrize("rule,factory", [("latest", low_quality_policy_factory), ("best-seen", fading_policy_factory)])
def test_rethresholded_run_equals_a_run_with_that_q_min(tmp_path, rule, factory):
    """A q_min 0 run read at q gives, episode by episode and budget by budget, what a run made with
    q_min = q records."""
    base = _eval(tmp_path / "q0", 0.0, rule, factory)
    qs = sorted(float(r["executed_quality"]) for r in base if r["executed_quality"])
    q = qs[len(qs) // 2]  # a threshold that aborts some episodes and keeps others
    again = _by_seed(_eval(tmp_path / "q", q, rule, factory))
    new, exact = rethreshold(base, q, 0.0, rule)
    assert exact
    flipped = 0
    for r in new:
        want = again[r["seed"]]
        assert r["outcome"] == want["outcome"] and r["budget_outcomes"] == want["budget_outcomes"], r["seed"]
        flipped += r["outcome"] != _by_seed(base)[r["seed"]]["outcome"]
    assert flipped > 0 and any(r["outcome"] == "success" for r in new)  # both branches were checked


def test_the_sweep_aborts_more_and_succeeds_less_as_q_min_rises(tmp_path):
    from acevis.eval.thresholds import sweep_rates

    rows = _eval(tmp_path / "q0", 0.0)
    pts = sweep_rates(rows, 0.0, "latest", [0.0, 0.3, 0.6, 0.9, 0.99])
    sr = [p[1].value for p in pts]
    ar = [p[2].value for p in pts]
    assert sr == sorted(sr, reverse=True) and ar == sorted(ar) and ar[0] == 0.0 and ar[-1] > 0.0
    assert all(p[1].lo <= p[1].value <= p[1].hi for p in pts)
    assert sweep_rates(rows, 0.5, "latest", [0.3, 0.6]) == [sweep_rates(rows, 0.5, "latest", [0.6])[0]]


def test_latest_rule_falls_back_to_step_qualities_and_best_seen_does_not():
    row = {"outcome": "success", "executed_quality": "0.9", "n_views": "3", "budget_outcomes": "success;failure;success;success",
           "step_best_quality": "0.5;0.8;0.9", "budget_quality": ""}
    assert budget_qualities(row, "latest") == [0.5, 0.8, 0.9, 0.9]
    assert budget_qualities(row, "best-seen") is None
    new, exact = rethreshold([row], 0.85, 0.0, "latest")
    assert exact and new[0]["budget_outcomes"] == "aborted;aborted;success;success" and new[0]["outcome"] == "success"
    new, exact = rethreshold([row], 0.95, 0.0, "best-seen")
    assert not exact and new[0]["outcome"] == "aborted" and new[0]["budget_outcomes"] == row["budget_outcomes"]


def test_a_threshold_below_the_runs_own_is_refused():
    with pytest.raises(ThresholdError, match="below the q_min the run used"):
        rethreshold([], 0.5, 0.9)


def test_compare_pairs_two_folders_on_their_shared_scenes(tmp_path, capsys):
    _eval(tmp_path / "a", 0.0, episodes=6)
    _eval(tmp_path / "b", 0.0, "best-seen", fading_policy_factory, episodes=4)
    assert cli_main(["compare", str(tmp_path / "a"), str(tmp_path / "b"), "--q-min", "0,0.5", "--out",
                     str(tmp_path / "cmp.md"), "--plot", str(tmp_path / "sweep.png")]) == 0
    text = (tmp_path / "cmp.md").read_text()
    assert capsys.readouterr().out.startswith(text.strip())  # printed and written alike
    import matplotlib.image

    img = matplotlib.image.imread(tmp_path / "sweep.png")
    assert img.shape[0] > 300 and img.shape[1] > 500 and img[..., :3].std() > 0.05  # a drawn figure
    runs = load_runs([tmp_path / "a", tmp_path / "b"])
    assert [r.label for r in runs] == ["a/fixed-traj", "b/fixed-traj"]
    a, b = (_by_seed(r.rows) for r in runs)
    shared = sorted(set(a) & set(b))
    only_a = sum(a[s]["outcome"] == "success" and b[s]["outcome"] != "success" for s in shared)
    only_b = sum(b[s]["outcome"] == "success" and a[s]["outcome"] != "success" for s in shared)
    paired = text[text.index("paired on shared seeds and scenes"):]  # the first one: q_min 0
    line = next(x for x in paired.splitlines() if x.startswith("| b/fixed-traj |"))
    cells = [c.strip() for c in line.strip("|").split("|")]
    assert cells[1] == str(len(shared)) == "4" and cells[3] == str(only_a) and cells[4] == str(only_b)
    assert "## q_min = 0.5" in text and "| a/fixed-traj | 6 |" in text


def test_compare_leaves_out_seeds_whose_scene_differs(tmp_path, capsys):
    _eval(tmp_path / "a", 0.0, episodes=3)
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    rows = (tmp_path / "b" / "episodes.csv").read_text().splitlines()
    h = read_rows(tmp_path / "b" / "episodes.csv")[0]["scene_hash"]
    rows[1] = rows[1].replace(h, "0" * len(h))  # seed 1000000 "ran on another scene"
    (tmp_path / "b" / "episodes.csv").write_text("\n".join(rows) + "\n")
    runs = load_runs([tmp_path / "a", tmp_path / "b"])
    labelled = [dict(x, policy=r.label) for r in runs for x in r.rows]
    kept = paired_rows(runs, labelled, "a/fixed-traj")
    assert len(kept) == 5 and all(not (x["policy"] == "b/fixed-traj" and x["seed"] == "1000000") for x in kept)
    assert cli_main(["compare", str(tmp_path / "a"), str(tmp_path / "b")]) == 0
    err = capsys.readouterr().err
    assert "different scenes on 1 shared seed(s) (e.g. 1000000)" in err


def test_compare_errors_name_the_folder_and_the_value(tmp_path, capsys):
    assert cli_main(["compare", str(tmp_path / "nothing")]) == 2
    assert f"{tmp_path / 'nothing' / 'episodes.csv'} does not exist" in capsys.readouterr().err
    _eval(tmp_path / "a", 0.5, episodes=2)
    assert cli_main(["compare", str(tmp_path / "a"), "--q-min", "0.7,x"]) == 2
    assert "--q-min: expected comma-separated numbers in [0, 1], got '0.7,x'" in capsys.readouterr().err
    assert cli_main(["compare", str(tmp_path / "a"), "--q-min", "0.2,0.7"]) == 0
    out = capsys.readouterr().out
    sweep = next(x for x in out.splitlines() if x.startswith("| fixed-traj | 2 |"))
    assert sweep.split("|")[3].strip() == "-"  # 0.2 is below the run's own q_min 0.5
    saved = json.loads((tmp_path / "a" / "config.json").read_text())
    assert saved["identity"]["loop"]["q_min"] == 0.5


def _paired_cells(text, label):
    paired = text[text.index("paired on shared seeds and scenes"):]
    line = next(x for x in paired.splitlines() if x.startswith(f"| {label} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_a_pool_of_two_seed_ranges_is_one_run_per_policy(tmp_path, capsys):
    """a+c (seeds 1000000.. and 1000100..) against b+d (the same seeds, another setting): one paired
    test over all scenes, whose counts are the sums of the two halves' tests."""
    pols = ("fixed-traj", "initial-view")
    _eval(tmp_path / "a", 0.0, episodes=4, policies=pols)
    _eval(tmp_path / "c", 0.0, episodes=3, policies=pols, seed_base=1000100)
    _eval(tmp_path / "b", 0.0, "best-seen", fading_policy_factory, episodes=4, policies=pols)
    _eval(tmp_path / "d", 0.0, "best-seen", fading_policy_factory, episodes=3, policies=pols, seed_base=1000100)
    halves = []
    for x, y in (("a", "b"), ("c", "d")):
        assert cli_main(["compare", str(tmp_path / x), str(tmp_path / y)]) == 0
        halves.append(_paired_cells(capsys.readouterr().out, f"{y}/fixed-traj"))
    a, b, c, d = (str(tmp_path / n) for n in "abcd")
    assert cli_main(["compare", f"{a}+{c}", f"{b}+{d}", "--policies", "fixed-traj"]) == 0
    text = capsys.readouterr().out
    cells = _paired_cells(text, "b+d/fixed-traj")
    assert cells[1] == "7" and "| a+c/fixed-traj | 7 |" in text
    assert [int(cells[3]), int(cells[4])] == [sum(int(h[3]) for h in halves), sum(int(h[4]) for h in halves)]
    runs = load_runs([[tmp_path / "a", tmp_path / "c"]])
    assert [r.label for r in runs] == list(pols) and {len(r.rows) for r in runs} == {7}
    assert sorted({int(x["seed"]) for x in runs[0].rows}) == [1000000, 1000001, 1000002, 1000003, 1000100, 1000101, 1000102]


def test_a_pool_refuses_repeated_seeds_and_other_loop_settings(tmp_path, capsys):
    _eval(tmp_path / "a", 0.0, episodes=2)
    _eval(tmp_path / "b", 0.0, episodes=2)
    _eval(tmp_path / "q", 0.5, episodes=2, seed_base=1000100)
    a, b, q = (str(tmp_path / n) for n in "abq")
    assert cli_main(["compare", f"{a}+{b}"]) == 2
    err = capsys.readouterr().err
    assert f"{b}: fixed-traj seed 1000000 is also in {a}" in err and len(err.strip().splitlines()) == 1
    assert cli_main(["compare", f"{a}+{q}"]) == 2
    assert "ran with other loop settings {'q_min': (0.0, 0.5)}: they cannot be pooled" in capsys.readouterr().err


def test_a_pool_of_different_checkpoints_warns(tmp_path, capsys):
    _eval(tmp_path / "a", 0.0, episodes=2)
    _eval(tmp_path / "c", 0.0, episodes=2, seed_base=1000100)
    path = tmp_path / "c" / "episodes.csv"
    with path.open(newline="") as f:
        reader = csv.DictReader(f)
        fields, rows = reader.fieldnames, list(reader)
    for r in rows:  # the second folder's episodes "ran with another checkpoint"
        r["checkpoint_hash"] = "f" * 64
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields)
        w.writeheader()
        w.writerows(rows)
    assert cli_main(["compare", f"{tmp_path / 'a'}+{tmp_path / 'c'}"]) == 0
    assert "fixed-traj: the pooled folders used different checkpoints" in capsys.readouterr().err


def _rows_from(qualities, outcomes):
    return [{"seed": str(i), "outcome": o, "success": str(int(o == "success")), "executed_quality": f"{q:.4f}",
             "budget_outcomes": ""} for i, (q, o) in enumerate(zip(qualities, outcomes, strict=True))]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.lists(st.tuples(st.floats(0.0, 1.0), st.sampled_from(["success", "failure"])),
                         min_size=1, max_size=30), min_size=1, max_size=3),
       st.floats(0.0, 1.0))
def test_the_threshold_at_an_abort_rate_is_the_grid_point_whose_mean_abort_rate_is_nearest(runs_spec, target):
    from acevis.eval.thresholds import q_min_at_abort_rate

    runs = [_rows_from([q for q, _ in spec], [o for _, o in spec]) for spec in runs_spec]
    q, ar = q_min_at_abort_rate(runs, 0.0, target)

    def mean_ar(qq):
        return sum(sum(r["outcome"] == "aborted" for r in rethreshold(rows, qq, 0.0)[0]) / len(rows)
                   for rows in runs) / len(runs)

    assert ar == pytest.approx(mean_ar(q))
    grid = [round(k * 0.01, 10) for k in range(100)]
    assert q in grid
    assert all(abs(mean_ar(g) - target) >= abs(ar - target) - 1e-9 for g in grid)
    # the lowest of the nearest: no lower grid point is as near
    assert all(abs(mean_ar(g) - target) > abs(ar - target) + 1e-12 for g in grid if g < q - 1e-12)


def test_the_threshold_at_an_abort_rate_refuses_what_it_cannot_answer():
    from acevis.eval.thresholds import q_min_at_abort_rate

    rows = _rows_from([0.5, 0.9], ["success", "failure"])
    with pytest.raises(ThresholdError, match="at least one run"):
        q_min_at_abort_rate([], 0.0, 0.1)
    with pytest.raises(ThresholdError, match="at least one run"):
        q_min_at_abort_rate([rows, []], 0.0, 0.1)
    with pytest.raises(ThresholdError, match="1.5"):
        q_min_at_abort_rate([rows], 0.0, 1.5)
    q, ar = q_min_at_abort_rate([rows], 0.3, 0.0)  # starts from the run's own q_min
    assert q == 0.3 and ar == 0.0


def test_compare_at_an_abort_rate_reads_each_run_at_its_own_threshold(tmp_path, capsys):
    from acevis.eval.thresholds import q_min_at_abort_rate

    _eval(tmp_path / "a", 0.0, episodes=6)
    assert cli_main(["compare", str(tmp_path / "a"), "--abort-rate", "0.5"]) == 0
    out = capsys.readouterr().out
    rows = read_rows(tmp_path / "a" / "episodes.csv")
    q, ar = q_min_at_abort_rate([rows], 0.0, 0.5)
    section = out[out.index("## Each run at the q_min where it aborts 50 % of its episodes"):]
    assert f"fixed-traj: q_min {q:.2f} (aborts {100 * ar:.1f} %)" in section
    new, _ = rethreshold(rows, q, 0.0)
    sr = sum(r["outcome"] == "success" for r in new) / len(new)
    line = next(x for x in section.splitlines() if x.startswith("| fixed-traj |"))
    cells = [c.strip() for c in line.strip("|").split("|")]  # policy, N, SR, FR, AR, ...
    assert cells[2].startswith(f"{100 * sr:.1f} %") and cells[4].startswith(f"{100 * ar:.1f} %")
    with pytest.raises(SystemExit) as err:
        cli_main(["compare", str(tmp_path / "a"), "--abort-rate", "1.5"])
    assert err.value.code == 2 and "--abort-rate: expected a number in [0, 1], got 1.5" in capsys.readouterr().err
