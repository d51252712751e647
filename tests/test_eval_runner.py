"""Batch evaluation logic on the analytic source: seeding, resume, kill, budget trials, workers."""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path

import pytest
from test_eval_fixtures import (
    BarrierSource,
    SeededSource,
    fading_policy_factory,
    low_quality_policy_factory,
    policy_factory,
)

from acevis.core.loop import LoopConfig, run_episode
from acevis.eval import EvalConfig, ResumeMismatchError, evaluate
from acevis.eval.store import read_rows

TESTS = Path(__file__).parent


def cfg(policies=("initial-view", "fixed-traj"), episodes=3, workers=0, t_max=4, **kw) -> EvalConfig:
    return EvalConfig(policies=list(policies), episodes=episodes, workers=workers, loop=LoopConfig(t_max=t_max),
                      source="test_eval_fixtures:SeededSource", **kw)


def run(c: EvalConfig, out, factory=policy_factory, report: bool = False, **kw):
    return evaluate(c, out, source_factory=SeededSource, policy_factory=factory, progress=False, report=report, **kw)


def keyed(rows):
    return {(r["policy"], int(r["seed"])): r for r in rows}


def test_every_policy_sees_the_same_seeded_scenes(tmp_path):
    res = run(cfg(episodes=3), tmp_path, report=True)
    rows = read_rows(tmp_path / "episodes.csv")
    assert len(rows) == 6 and len(res.new_rows) == 6
    assert sorted({int(r["seed"]) for r in rows}) == [1000000, 1000001, 1000002]
    by_seed: dict[int, set[str]] = {}
    for r in rows:
        by_seed.setdefault(int(r["seed"]), set()).add(r["scene_hash"])
    assert all(len(h) == 1 for h in by_seed.values())  # both policies: the same scene per seed
    assert len({next(iter(h)) for h in by_seed.values()}) == 3  # and a different scene per seed
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["policies"] == ["initial-view", "fixed-traj"] and saved["t_max"] == 4
    assert saved["identity"]["loop"]["t_max"] == 4 and saved["runs"][0]["missing_at_start"] == 6
    assert (tmp_path / "table.md").exists() and (tmp_path / "k_views.png").exists()


def test_two_runs_give_the_same_scenes_and_results(tmp_path):
    run(cfg(episodes=3), tmp_path / "a")
    run(cfg(episodes=3), tmp_path / "b")
    a, b = keyed(read_rows(tmp_path / "a/episodes.csv")), keyed(read_rows(tmp_path / "b/episodes.csv"))
    assert a.keys() == b.keys()
    for k in a:
        for col in ("scene_hash", "target_bbox", "outcome", "n_views", "budget_outcomes", "step_best_quality"):
            assert a[k][col] == b[k][col], (k, col)


def test_resume_runs_only_the_missing_episodes(tmp_path):
    first = run(cfg(episodes=4), tmp_path, max_new=3)
    assert len(first.new_rows) == 3 and len(first.skipped) == 5
    before = read_rows(tmp_path / "episodes.csv")
    second = run(cfg(episodes=4), tmp_path)
    assert second.n_existing == 3 and len(second.new_rows) == 5
    rows = read_rows(tmp_path / "episodes.csv")
    counts = Counter((r["policy"], int(r["seed"])) for r in rows)
    assert len(counts) == 8 and set(counts.values()) == {1}
    assert rows[:3] == before  # finished rows are never rewritten
    assert run(cfg(episodes=4), tmp_path).new_rows == []  # nothing left
    # extending: more episodes and another policy run only what is new
    more = run(cfg(policies=("initial-view", "fixed-traj", "top-view"), episodes=5), tmp_path)
    assert len(more.new_rows) == 2 + 5
    saved = json.loads((tmp_path / "config.json").read_text())
    assert saved["episodes"] == 5 and len(saved["runs"]) == 4 and "top-view" in saved["identity"]["policies"]
    # a run of some of the policies (a retry, a top-up) keeps the table's order of policies
    run(cfg(policies=("fixed-traj",), episodes=5), tmp_path)
    assert json.loads((tmp_path / "config.json").read_text())["policies"] == ["initial-view", "fixed-traj", "top-view"]


def test_resume_refuses_a_different_configuration(tmp_path):
    run(cfg(episodes=2), tmp_path)
    with pytest.raises(ResumeMismatchError, match=r"loop\.t_max: 4 \(existing\) vs 5 \(now\)"):
        run(cfg(episodes=2, t_max=5), tmp_path)
    with pytest.raises(ResumeMismatchError, match="seed_base"):
        run(cfg(episodes=2, seed_base=7), tmp_path)
    from acevis.eval.runner import resolve_policy_configs

    pc = resolve_policy_configs(["fixed-traj"], ["n_views=3"])
    with pytest.raises(ResumeMismatchError, match=r"policies\.fixed-traj\.config\.n_views"):
        run(cfg(episodes=2, policy_configs=pc), tmp_path)
    # without config.json the rows' config_hash still guards the folder
    (tmp_path / "config.json").unlink()
    with pytest.raises(ResumeMismatchError, match="config_hash"):
        run(cfg(episodes=2, t_max=5), tmp_path)
    assert len(read_rows(tmp_path / "episodes.csv")) == 4  # nothing was added or lost


def test_budget_outcomes_equal_reruns_with_a_smaller_view_budget(tmp_path):
    """k-views SR is exact: the recorded budget-k outcome is what the loop gives with T_max = k."""
    run(cfg(policies=("fixed-traj",), episodes=3, t_max=4), tmp_path, factory=low_quality_policy_factory)
    rows = read_rows(tmp_path / "episodes.csv")
    outcomes = set()
    for r in rows:
        budget = r["budget_outcomes"].split(";")
        assert len(budget) == 4 and budget[-1] == r["outcome"] and int(r["n_views"]) == 4
        for k in range(1, 5):
            src = SeededSource()
            res = run_episode(src, low_quality_policy_factory("fixed-traj", None), int(r["seed"]),
                              config=LoopConfig(t_max=k))
            assert res.end.outcome.value == budget[k - 1], (r["seed"], k)
            outcomes.add(budget[k - 1])
    assert "aborted" in outcomes and "success" in outcomes  # the check covered both branches


def test_best_seen_budget_outcomes_follow_the_best_seen_rule(tmp_path):
    """With --execute-grasp best-seen the budget-k grasp is best-seen's over steps 1..k (not view
    k's own best): the recorded outcome is again what the loop gives with T_max = k."""
    loop = LoopConfig(t_max=4, execute_grasp="best-seen")
    c = EvalConfig(policies=["fixed-traj"], episodes=4, workers=0, loop=loop, source="test_eval_fixtures:SeededSource")
    run(c, tmp_path, factory=fading_policy_factory)
    outcomes, differs = set(), 0
    for r in read_rows(tmp_path / "episodes.csv"):
        budget = r["budget_outcomes"].split(";")
        for k in range(1, 5):
            res = run_episode(SeededSource(), fading_policy_factory("fixed-traj", None), int(r["seed"]),
                              config=LoopConfig(t_max=k, execute_grasp="best-seen"))
            assert res.end.outcome.value == budget[k - 1], (r["seed"], k)
            latest = run_episode(SeededSource(), fading_policy_factory("fixed-traj", None), int(r["seed"]),
                                 config=LoopConfig(t_max=k))
            differs += latest.end.outcome.value != budget[k - 1]
            outcomes.add(budget[k - 1])
    assert "success" in outcomes and differs > 0  # the rule matters on these scenes


def test_episode_errors_are_recorded_and_can_be_retried(tmp_path):
    res = run(cfg(policies=("top-view",), episodes=2), tmp_path, factory=_failing_factory)
    assert [r["outcome"] for r in res.new_rows] == ["error", "error"]
    assert "RuntimeError: detector exploded" in res.new_rows[0]["error"]
    assert run(cfg(policies=("top-view",), episodes=2), tmp_path, factory=_failing_factory).new_rows == []
    again = run(cfg(policies=("top-view",), episodes=2, retry_errors=True), tmp_path)
    assert [r["outcome"] for r in again.new_rows] != ["error", "error"]
    rows = read_rows(tmp_path / "episodes.csv")
    assert len(rows) == 2 and all(r["outcome"] != "error" for r in rows)


class _Exploding:
    def detect(self, *a, **k):  # type: ignore[no-untyped-def]
        raise RuntimeError("detector exploded")


def _failing_factory(name, c):  # type: ignore[no-untyped-def]
    p = policy_factory(name, c)
    p.detector = _Exploding()
    return p


@pytest.mark.slow
def test_worker_processes_give_the_same_rows_as_in_process(tmp_path):
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    evaluate(cfg(episodes=4, workers=2), tmp_path / "p", source_factory=functools.partial(BarrierSource, str(barrier)),
             policy_factory=policy_factory, progress=False, report=False)
    run(cfg(episodes=4, workers=0), tmp_path / "i")
    p, i = keyed(read_rows(tmp_path / "p/episodes.csv")), keyed(read_rows(tmp_path / "i/episodes.csv"))
    assert p.keys() == i.keys() and len(p) == 8
    for k in p:
        for col in ("scene_hash", "outcome", "n_views", "budget_outcomes", "step_best_quality"):
            assert p[k][col] == i[k][col], (k, col)
    assert len({r["worker"] for r in p.values()}) == 2  # both processes worked
    assert {r["worker"] for r in p.values()}.isdisjoint({r["worker"] for r in i.values()})


KILL_SCRIPT = """
import sys
sys.path[:0] = [{tests!r}]
from acevis.core.loop import LoopConfig
from acevis.eval import EvalConfig, evaluate
from test_eval_fixtures import SeededSource, policy_factory

class SlowSource(SeededSource):
    def observe(self, T):
        import time
        time.sleep(0.15)
        return super().observe(T)

if __name__ == "__main__":
    c = EvalConfig(policies=["initial-view", "fixed-traj"], episodes=6, workers=int(sys.argv[2]),
                   loop=LoopConfig(t_max=4), source="test_eval_fixtures:SeededSource")
    evaluate(c, sys.argv[1], source_factory=SlowSource if sys.argv[3] == "slow" else SeededSource,
             policy_factory=policy_factory, progress=False)
"""


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_evaluation_resumes_with_each_episode_once(tmp_path, sig):
    script = tmp_path / "evalkill.py"
    script.write_text(KILL_SCRIPT.format(tests=str(TESTS)))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(TESTS)}
    proc = subprocess.Popen([sys.executable, str(script), str(out), "2", "slow"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    csv_path = out / "episodes.csv"
    deadline = time.time() + 120
    try:
        while time.time() < deadline:
            if csv_path.exists() and len(read_rows(csv_path)) >= 3:
                break
            assert proc.poll() is None, proc.communicate()[1].decode()[-2000:]
            time.sleep(0.05)
        else:
            pytest.fail("no rows appeared")
        os.kill(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        time.sleep(0.5)
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # orphaned workers of a SIGKILLed parent
        except ProcessLookupError:
            pass
    n_before = len(read_rows(csv_path))
    assert 3 <= n_before < 12
    if sig == signal.SIGTERM:  # handled: workers stopped, the run marked interrupted, the table written
        assert proc.returncode == 0
        assert json.loads((out / "config.json").read_text())["runs"][-1]["interrupted"] is True
        assert (out / "table.md").exists()
    subprocess.run([sys.executable, str(script), str(out), "0", "fast"], env=env, check=True, timeout=300,
                   capture_output=True)
    rows = read_rows(csv_path)
    counts = Counter((r["policy"], int(r["seed"])) for r in rows)
    assert len(counts) == 12 and set(counts.values()) == {1}
    saved = json.loads((out / "config.json").read_text())
    assert saved["runs"][-1]["missing_at_start"] == 12 - n_before


def test_a_folder_from_before_added_columns_and_fields_still_resumes(tmp_path):
    """episodes.csv written before ``robot_time`` existed gets the column (old rows kept, empty
    there); a loop/sim field added since at its old value changes neither identity nor hash."""
    import csv as _csv

    from acevis.eval.spec import ADDED_AT_DEFAULT, without_added_defaults
    from acevis.eval.store import COLUMNS, EpisodeStore, read_rows

    old_cols = [c for c in COLUMNS if c != "robot_time"]
    path = tmp_path / "episodes.csv"
    with path.open("w", newline="") as f:
        w = _csv.writer(f, lineterminator="\n")
        w.writerow(old_cols)
        w.writerow(["top-view" if c == "policy" else "1000000" if c == "seed" else "success" if c == "outcome"
                    else "1" if c in ("n_views", "success") else "" for c in old_cols])
    with EpisodeStore(path) as store:
        store.append({"policy": "top-view", "seed": 1000001, "outcome": "failure", "n_views": 1, "robot_time": 0.5})
    rows = read_rows(path)
    assert next(_csv.reader(path.open())) == list(COLUMNS)
    assert [(r["seed"], r["outcome"], r["robot_time"]) for r in rows] == [("1000000", "success", ""),
                                                                         ("1000001", "failure", "0.5")]
    assert without_added_defaults("loop", {"q_max": 0.9, "reachable_only": False}) == {"q_max": 0.9}
    assert without_added_defaults("loop", {"reachable_only": True}) == {"reachable_only": True}
    cfg = EvalConfig(policies=["top-view"], episodes=1)
    assert not set(ADDED_AT_DEFAULT["loop"]) & set(cfg.identity()["loop"])
    cfg2 = EvalConfig(policies=["top-view"], episodes=1, loop=LoopConfig(reachable_only=True))
    assert cfg2.config_hash("top-view") != cfg.config_hash("top-view")
