"""Performance benchmarks: print measured numbers and ratios per area.

Areas: tsdf (integration torch vs Open3D), sim (depth render, grasp trial, IK), loop (episode
wall time), model (imagination batched vs per view, GFLOP/s), record (logging cost), eval
(Table-1 episodes per hour, where an episode's time goes, Table 1's projected time), eval-workers
(1 vs 2 workers, logging cost), viewer (imagine latency, load time). Areas whose module is missing are
reported as such. Each figure prints beside its limit or peer measured in the same run and their
ratio; ``--json PATH`` writes ``{"machine": ..., "results": [...]}`` (:func:`acevis.bench.machine_info`:
CPU, threads, matmul GFLOP/s of the same run), the file ``scripts/render_performance.py`` renders
the docs performance page from.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.bench import AREAS

    p.add_argument("--only", default="", help=f"comma-separated areas (default all): {','.join(AREAS)}")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--device", default="cpu", help="torch device for model/TSDF benchmarks (cpu, cuda)")
    p.add_argument("--json", default="", help="also write the machine and the results to this JSON file")


def main(args: argparse.Namespace) -> int:
    from rich.console import Console

    from acevis.bench import AREAS, BenchOptions, BenchResult, machine_info

    areas = [a for a in args.only.split(",") if a] or list(AREAS)
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        print(f"acevis bench: unknown area(s) {unknown}; choose from {list(AREAS)}", file=sys.stderr)
        return 2
    opts = BenchOptions(quick=args.quick, device=args.device)
    console = Console()
    with console.status("measuring the machine (matmul rate) ..."):
        machine = machine_info(args.quick)
    console.print(machine_line(machine))
    results: list[BenchResult] = []
    for area in areas:
        module_name, _, func = AREAS[area].partition(":")
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            if e.name == module_name:
                console.print(f"[yellow]{area}: no benchmark module yet[/yellow]")
                continue
            raise
        with console.status(f"benchmarking {area} ..."):
            got = getattr(module, func or "run")(opts)
        results.extend(got)
        console.print(results_table(area, got))
        if area == "eval":
            console.print(breakdown_table(got))
    if args.json:
        write_json(args.json, machine, results)
    return 0


def machine_line(machine: dict) -> str:
    mm = ", ".join(f"{k.removeprefix('matmul_gflops_').replace('_', ' ')} {v:.0f}" for k, v in machine.items()
                   if k.startswith("matmul_gflops_") and isinstance(v, float))
    return (f"machine: {machine.get('cpu')}, {machine.get('cores')} cores, torch {machine.get('torch')} "
            f"({machine.get('torch_threads')} threads); fp32 matmul GFLOP/s: {mm} (this run)")


def results_table(area: str, got: list):
    """A rich table of one area's results: value, limit or peer, ratio, note."""
    from rich.table import Table

    table = Table(title=f"acevis bench: {area}", show_lines=False)
    for col in ("measurement", "value", "unit", "limit or peer (same run)", "ratio", "note"):
        table.add_column(col, justify="right" if col in ("value", "ratio") else "left")
    for r in got:
        lim = "" if r.limit is None else f"{r.limit:.4g} {r.unit}" + (f" ({r.limit_label})" if r.limit_label else "")
        ratio = "" if r.ratio is None else f"{r.ratio:.2f}"
        table.add_row(r.name, f"{r.value:.4g}", r.unit, lim, ratio, r.note)
    return table


def breakdown_table(got: list):
    """The eval area's episode-time breakdown: part, seconds per episode, share, a bar."""
    from rich.table import Table

    from acevis.bench.evaluation import breakdown_rows

    table = Table(title="acevis bench: eval, where a Table-1 episode's wall time goes", show_lines=False)
    for col in ("part", "s / episode", "share", ""):
        table.add_column(col, justify="right" if col in ("s / episode", "share") else "left")
    for part, seconds, share in breakdown_rows(got):
        table.add_row(part, f"{seconds:.3f}", f"{100 * share:.1f} %", "#" * max(0, round(40 * share)))
    return table


def write_json(path: str, machine: dict, results: list) -> None:
    with open(path, "w") as f:
        json.dump({"machine": machine, "results": [r.as_dict() for r in results]}, f, indent=2)
        f.write("\n")
