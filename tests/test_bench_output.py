"""`acevis bench` output: each figure beside its limit or peer, and the JSON the docs page is rendered from."""

from __future__ import annotations

import json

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
