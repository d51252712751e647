"""Render docs/performance.md and the benchmarks block of docs/guide.md from `acevis bench --json`.

    .venv/bin/acevis bench --only model,tsdf --json docs/results/performance.json
    .venv/bin/acevis bench --only eval --json /tmp/eval.json
    .venv/bin/python scripts/render_performance.py --merge /tmp/eval.json   # then renders
    .venv/bin/python scripts/render_performance.py [--check]

Every number on the page comes from docs/results/performance.json (the machine, its matmul rate
and every figure of one run, each beside its limit or peer measured in that run); nothing is typed
by hand. --check: exit 1 when the committed page or block differ from a fresh render.

--merge FILE (an `acevis bench --json` file of other areas, e.g. eval): its areas' results replace
those areas' in docs/results/performance.json, and its machine is kept beside them under
``area_machines`` (the page then names that run's command and machine in those areas' sections);
the other areas' figures are kept as they are.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import page_and_readme_main  # noqa: E402

DATA = ROOT / "docs" / "results" / "performance.json"
PAGE = ROOT / "docs" / "performance.md"
GUIDE = ROOT / "docs" / "guide.md"
START, END = "<!-- performance:start (scripts/render_performance.py) -->", "<!-- performance:end -->"


def _num(x: float) -> str:
    if x != x:
        return "n/a"
    if abs(x) >= 100:
        return f"{x:,.0f}"
    if abs(x) >= 10:
        return f"{x:.1f}"
    return f"{x:.3g}"


def _cell(text: str) -> str:
    return str(text).replace("|", "\\|")


def machine_text(m: dict) -> str:
    rates = [(k.removeprefix("matmul_gflops_").replace("_", " "), float(v)) for k, v in m.items()
             if k.startswith("matmul_gflops_")]
    mm = ", ".join(f"{v:.0f} GFLOP/s on {k}" for k, v in rates)
    load = m.get("load_avg")
    load_s = f", load average {load:.1f} at the start" if isinstance(load, (int, float)) else ""
    return (f"{m.get('cpu')}, {m.get('cores')} cores, torch {m.get('torch')} with {m.get('torch_threads')} threads, "
            f"Python {m.get('python')}; torch fp32 matmul (1024^2) {mm} (1 thread: CPU time), measured in the same run{load_s}; "
            f"{m.get('date_utc')} UTC")


def headline(results: list[dict]) -> str:
    """The figures that have a limit or peer: measurement, value, limit or peer, ratio."""
    rows = ["| measure | value | the limit or the peer (same run) | ratio |", "|---|---:|---|---:|"]
    for r in results:
        if r.get("limit") is None:
            continue
        ratio = r.get("ratio")
        lim = f"{_num(float(r['limit']))} {r['unit']}" + (f" ({r['limit_label']})" if r.get("limit_label") else "")
        rows.append(f"| {_cell(r['name'].strip())} | {_num(float(r['value']))} {r['unit']} | {_cell(lim)} | "
                    f"{'' if ratio is None else f'{ratio:.2f}'} |")
    return "\n".join(rows)


def everything(results: list[dict], area_machines: dict | None = None) -> str:
    out: list[str] = []
    for area in dict.fromkeys(r["area"] for r in results):
        out += [f"### {area}", ""]
        if area in (area_machines or {}):
            out += [f"From a run of its own (`acevis bench --only {area}`): {machine_text(area_machines[area])}.", ""]
        out += ["| measurement | value | unit | limit or peer | ratio | note |", "|---|---:|---|---|---:|---|"]
        for r in results:
            if r["area"] != area:
                continue
            lim = "" if r.get("limit") is None else f"{_num(float(r['limit']))}" + (
                f" ({r['limit_label']})" if r.get("limit_label") else "")
            ratio = "" if r.get("ratio") is None else f"{r['ratio']:.2f}"
            out.append(f"| {_cell(r['name'].strip())} | {_num(float(r['value']))} | {r['unit']} | {_cell(lim)} | {ratio} | "
                       f"{_cell(r.get('note', ''))} |")
        out.append("")
    return "\n".join(out)


def merge(path: Path, data_path: Path | None = None) -> None:
    """Fold the `acevis bench --json` file ``path`` into the performance JSON (see the module doc)."""
    target = DATA if data_path is None else data_path
    data = json.loads(target.read_text())
    new = json.loads(path.read_text())
    areas = list(dict.fromkeys(r["area"] for r in new["results"]))
    data["results"] = [r for r in data["results"] if r["area"] not in areas] + new["results"]
    machines = dict(data.get("area_machines", {}))
    for a in areas:
        machines[a] = new["machine"]
    data["area_machines"] = machines
    target.write_text(json.dumps(data, indent=2) + "\n")


def eval_section(results: list[dict], machine: dict | None, main_cmd: str) -> list[str]:
    """Table 1's throughput (`acevis bench --only eval`): episodes per hour, the projected Table-1
    time beside its target, where an episode's wall time goes, and each policy's episode time."""
    rows = [r for r in results if r["area"] == "eval"]
    if not any(r["name"].startswith("episode time: ") for r in rows):
        return []
    run = (f"Measured by `acevis bench --only eval` in a run of its own (merged with `--merge`; machine: "
           f"{machine_text(machine)})" if machine is not None else f"Measured by {main_cmd} (the machine above)")
    out = ["## Table 1: episodes per hour and where an episode's time goes", "",
           run + ". The episodes are `acevis eval --preset table1`'s (its policies, loop and first seeds), run "
           "in-process by the evaluation's own worker (view-budget outcomes included) on one torch thread, as "
           "each of Table 1's workers runs them. The parts are exclusive timers around the calls named in "
           "`acevis/bench/evaluation.py` (PARTS); *other* is the rest of the episode.", "",
           "| measure | value | the limit or the target | ratio |", "|---|---:|---|---:|"]
    for r in rows:
        if r["name"].startswith("episode time") or r.get("unit") not in ("ep/h", "min", "episodes", "x"):
            continue
        lim = "" if r.get("limit") is None else f"{_num(float(r['limit']))} {r['unit']}" + (
            f" ({r['limit_label']})" if r.get("limit_label") else "")
        ratio = "" if r.get("ratio") is None else f"{r['ratio']:.2f}"
        out.append(f"| {_cell(r['name'])} | {_num(float(r['value']))} {r['unit']} | {_cell(lim)} | {ratio} |")
    out += ["", "| part of an episode | wall s / episode | share, CPU time |", "|---|---:|---|"]
    for r in rows:
        if r["name"].startswith("episode time: "):
            out.append(f"| {_cell(r['name'].removeprefix('episode time: '))} | {float(r['value']):.3f} | "
                       f"{_cell(r.get('note', ''))} |")
    out += ["", "| policy | wall s / episode | CPU time; outcome and views per seed |", "|---|---:|---|"]
    for r in rows:
        if r["name"].startswith("episode time, "):
            out.append(f"| {_cell(r['name'].removeprefix('episode time, '))} | {float(r['value']):.3f} | "
                       f"{_cell(r.get('note', ''))} |")
    note = next((r.get("note", "") for r in rows if r.get("unit") == "ep/h"), "")
    out += ["", f"Run: {_cell(note)}.", ""]
    return out


def render() -> tuple[str, str]:
    data = json.loads(DATA.read_text())
    m, results = data["machine"], data["results"]
    area_machines: dict = data.get("area_machines", {})
    main_results = [r for r in results if r["area"] not in area_machines]
    areas = ",".join(dict.fromkeys(r["area"] for r in main_results))
    cmd = f"`acevis bench --only {areas} --json docs/results/{DATA.name}`"
    page = "\n".join([
        "# Performance", "",
        "<!-- rendered by scripts/render_performance.py from docs/results/performance.json: do not edit -->", "",
        f"Measured by {cmd}, rendered by `scripts/render_performance.py`. Every figure stands beside",
        "its limit or peer measured in the same run (the matmul rate, Open3D, the previous",
        "algorithm on the same rays) or its target; ratio = value / limit (for times, above 1 is slower).",
        "The ray casting, TSDF integration, tri-plane sampling and imagined-depth rendering run in small C",
        "kernels compiled on first use (`acevis/core/ckernel.py`); the rows marked as the torch code or the",
        "previous code are the same calls with `ACEVIS_CKERNEL=0`, the code before the kernels, in the same run.", "",
        f"**Machine:** {machine_text(m)}.", "",
        "## Against the limit or the peer", "", headline(main_results), "",
        *eval_section(results, area_machines.get("eval"), cmd),
        "## Every figure of the run", "", everything(results, area_machines),
        "The machine is shared: times are the best or the median of repeated runs (the note says which).", "",
    ])
    block = "\n".join([
        START, "",
        f"From {cmd} ({machine_text(m)}); all figures: [docs/performance.md](performance.md).", "",
        headline(main_results), "", END,
    ])
    return page, block


def main() -> int:
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--merge", action="append", default=[], type=Path)
    args, rest = ap.parse_known_args()
    for path in args.merge:
        merge(path)
    sys.argv = [sys.argv[0], *rest]
    return page_and_readme_main("render_performance", __doc__, render, PAGE, GUIDE, START, END)


if __name__ == "__main__":
    raise SystemExit(main())
