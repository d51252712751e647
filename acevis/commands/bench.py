"""Performance benchmarks: print measured numbers and ratios per area.

Areas: tsdf (integration torch vs Open3D), sim (depth render, grasp trial, IK), loop (episode
wall time), model (imagination batched vs per view, GFLOP/s), record (logging cost), eval
(episodes per hour), viewer (imagine latency, load time). Areas whose module is missing are
reported as such.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
from dataclasses import asdict


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.bench import AREAS

    p.add_argument("--only", default="", help=f"comma-separated areas (default all): {','.join(AREAS)}")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (smoke run)")
    p.add_argument("--device", default="cpu", help="torch device for model/TSDF benchmarks (cpu, cuda)")
    p.add_argument("--json", default="", help="also write the results to this JSON file")


def main(args: argparse.Namespace) -> int:
    from rich.console import Console
    from rich.table import Table

    from acevis.bench import AREAS, BenchOptions, BenchResult

    areas = [a for a in args.only.split(",") if a] or list(AREAS)
    unknown = [a for a in areas if a not in AREAS]
    if unknown:
        print(f"acevis bench: unknown area(s) {unknown}; choose from {list(AREAS)}", file=sys.stderr)
        return 2
    opts = BenchOptions(quick=args.quick, device=args.device)
    console = Console()
    results: list[BenchResult] = []
    for area in areas:
        try:
            module = importlib.import_module(AREAS[area])
        except ModuleNotFoundError as e:
            if e.name == AREAS[area]:
                console.print(f"[yellow]{area}: no benchmark module yet[/yellow]")
                continue
            raise
        with console.status(f"benchmarking {area} ..."):
            got = module.run(opts)
        results.extend(got)
        table = Table(title=f"acevis bench: {area}", show_lines=False)
        for col in ("measurement", "value", "unit", "note"):
            table.add_column(col, justify="right" if col == "value" else "left")
        for r in got:
            table.add_row(r.name, f"{r.value:.4g}", r.unit, r.note)
        console.print(table)
    if args.json:
        with open(args.json, "w") as f:
            json.dump([asdict(r) for r in results], f, indent=2)
    return 0
