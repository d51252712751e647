"""`acevis bench` output: each figure beside its limit or peer, and the JSON the docs page is rendered from."""

from __future__ import annotations

import json

import pytest

from acevis.bench import BenchResult, machine_info
from acevis.commands.bench import machine_line, results_table, write_json


def test_results_carry_their_limit_and_ratio(tmp_path):
    from rich.console import Console

    got = [BenchResult("tsdf", "ray casting", 3.0, "M rays/s", "note", limit=2.0, limit_label="target per core"),
           BenchResult("tsdf", "no limit", 1.0, "ms")]
    assert got[0].ratio == 1.5 and got[1].ratio is None
    console = Console(width=200, record=True)
    console.print(results_table("tsdf", got))
    text = console.export_text()
    assert "limit or peer" in text and "2 M rays/s (target per core)" in text and "1.50" in text
    machine = machine_info(quick=True)
    assert {"cpu", "cores", "torch_threads", "matmul_gflops_1_thread"} <= set(machine)
    assert float(machine["matmul_gflops_1_thread"]) > 0  # type: ignore[arg-type]
    assert "matmul" in machine_line(machine)
    path = tmp_path / "bench.json"
    write_json(str(path), machine, got)
    data = json.loads(path.read_text())
    assert data["machine"]["cpu"] == machine["cpu"]
    assert data["results"][0]["limit"] == 2.0 and data["results"][0]["ratio"] == 1.5
    assert data["results"][1]["limit"] is None


@pytest.mark.sim
def test_eval_breakdown_parts_sum_to_the_episode(tmp_path):
    """`acevis bench --only eval`'s breakdown on one quick Table-1 episode: every part present and
    non-negative, and together the episode's time (the worker's own ``wall_time``) within 5 % +
    50 ms: the parts are exclusive (a wrapped call inside another counts once). No timing asserts."""
    pytest.importorskip("sapien", reason="the eval bench runs SAPIEN episodes (the sim extra; CI installs it)")
    from acevis.bench.evaluation import PARTS, summarize, time_table1_episodes

    got = time_table1_episodes(["top-view"], 1, tmp_path, warm_up=False)
    assert len(got) == 1
    t = got[0]
    assert set(t.parts) == set(PARTS) and set(t.parts_cpu) == set(PARTS)
    assert all(v >= 0.0 for v in t.parts.values()), t.parts
    assert t.parts["render"] > 0 and t.parts["tsdf"] > 0 and t.parts["model"] > 0 and t.parts["physics"] > 0
    assert t.parts["logging"] == 0.0  # --log none, as Table 1 ran
    total = sum(t.parts.values())
    assert abs(total - t.wall) < 1e-9
    assert abs(total - t.row_wall) <= 0.05 * t.row_wall + 0.05, (total, t.row_wall)
    results = summarize(got, ["top-view"], 1, "none")
    names = {r.name for r in results}
    assert {f"episode time: {p}" for p in PARTS} <= names
    projected = [r for r in results if r.name.startswith("projected Table 1")]
    assert projected and all(r.limit == 25.0 and r.unit == "min" for r in projected)


def test_part_timer_counts_nested_calls_once_and_restores():
    """PartTimer: a wrapped call inside another counts for its own part only (the parts never
    overlap), instance and class wraps are undone by restore. No timing asserts."""
    import time

    from acevis.bench.evaluation import PARTS, PartTimer

    class Robot:
        def ik(self) -> int:
            return sum(range(20000))

    class Policy:
        def __init__(self, robot: Robot) -> None:
            self.robot = robot

        def plan(self) -> int:
            return self.robot.ik() + self.robot.ik()

    robot, policy = Robot(), Policy(Robot())
    timer = PartTimer()
    timer.wrap(Robot, "ik", "ik")          # a class's function
    timer.wrap(policy, "plan", "model")    # an instance's method
    w0 = time.perf_counter()
    assert policy.plan() == 2 * sum(range(20000)) and robot.ik() == sum(range(20000))
    total = time.perf_counter() - w0
    assert set(timer.wall) == set(PARTS) and all(v >= 0.0 for v in timer.wall.values())
    assert timer.wall["ik"] > 0 and sum(timer.wall.values()) <= total
    timer.restore()
    assert "plan" not in policy.__dict__ and Robot.ik.__name__ == "ik" and not hasattr(Robot.ik, "__wrapped__")
    before = dict(timer.wall)
    policy.plan()
    assert timer.wall == before
