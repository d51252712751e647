"""The Ray path of the batch evaluation on a local Ray instance: same rows as in-process."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from test_eval_fixtures import SeededSource, policy_factory

from acevis.core.loop import LoopConfig
from acevis.eval import EvalConfig, evaluate
from acevis.eval.store import read_rows

TESTS = Path(__file__).parent


def cfg(workers: int, ray: str | None) -> EvalConfig:
    return EvalConfig(policies=["initial-view", "fixed-traj"], episodes=3, workers=workers, ray=ray,
                      loop=LoopConfig(t_max=4), source="test_eval_fixtures:SeededSource")


@pytest.mark.ray
@pytest.mark.slow
def test_ray_actors_give_the_same_rows_as_in_process(tmp_path):
    import ray

    path = os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"PYTHONPATH": path}})  # actors import the test fixtures by name
    try:
        res = evaluate(cfg(2, "local"), tmp_path / "ray", source_factory=SeededSource,
                       policy_factory=policy_factory, progress=False, report=False)
        assert len(res.new_rows) == 6
        # resume on Ray too: nothing left to run
        again = evaluate(cfg(2, "local"), tmp_path / "ray", source_factory=SeededSource,
                         policy_factory=policy_factory, progress=False, report=False)
        assert again.new_rows == [] and again.n_existing == 6
    finally:
        ray.shutdown()
    evaluate(cfg(0, None), tmp_path / "inline", source_factory=SeededSource, policy_factory=policy_factory,
             progress=False, report=False)
    r = {(x["policy"], x["seed"]): x for x in read_rows(tmp_path / "ray/episodes.csv")}
    i = {(x["policy"], x["seed"]): x for x in read_rows(tmp_path / "inline/episodes.csv")}
    assert r.keys() == i.keys()
    for k in r:
        for col in ("scene_hash", "outcome", "n_views", "budget_outcomes", "step_best_quality"):
            assert r[k][col] == i[k][col], (k, col)
    assert all(x["worker"].split(":")[1] != str(os.getpid()) for x in r.values())  # ran in the actors
