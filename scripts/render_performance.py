"""Render docs/performance.md and the benchmarks block of docs/guide.md from `acevis bench --json`.

    .venv/bin/acevis bench --only model,tsdf --json docs/results/performance.json
    .venv/bin/python scripts/render_performance.py [--check]

Every number on the page comes from docs/results/performance.json (the machine, its matmul rate
and every figure of one run, each beside its limit or peer measured in that run); nothing is typed
by hand. --check: exit 1 when the committed page or block differ from a fresh render.
"""

from __future__ import annotations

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


def everything(results: list[dict]) -> str:
    out: list[str] = []
    for area in dict.fromkeys(r["area"] for r in results):
        out += [f"### {area}", "", "| measurement | value | unit | limit or peer | ratio | note |",
                "|---|---:|---|---|---:|---|"]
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


def render() -> tuple[str, str]:
    data = json.loads(DATA.read_text())
    m, results = data["machine"], data["results"]
    areas = ",".join(dict.fromkeys(r["area"] for r in results))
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
        "## Against the limit or the peer", "", headline(results), "",
        "## Every figure of the run", "", everything(results),
        "The machine is shared: times are the best or the median of repeated runs (the note says which).", "",
    ])
    block = "\n".join([
        START, "",
        f"From {cmd} ({machine_text(m)}); all figures: [docs/performance.md](performance.md).", "",
        headline(results), "", END,
    ])
    return page, block


def main() -> int:
    return page_and_readme_main("render_performance", __doc__, render, PAGE, GUIDE, START, END)


if __name__ == "__main__":
    raise SystemExit(main())
