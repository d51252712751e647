"""Render the numbers of README.md's and docs/guide.md's prose that no other renderer covers, from the
files they come from.

    .venv/bin/python scripts/render_prose.py [--check]

- README, the Table-1 run paragraph (block ``table1-run``): policies, scenes, wall time, cores and CPU of
  the runs that wrote docs/results/table1/ and of the declared confirmatory run(s) of CONFIRM
  (each folder's config.json: ``episodes``, ``seed_base``, ``policies``, and per
  run ``wall_time_s`` and ``hardware``).
- docs/guide.md, the benchmarks of the areas docs/performance.md does not measure (block
  ``bench-areas``): sim, loop and record from docs/results/bench.json, eval (workers, recording cost)
  from docs/results/bench_eval.json, each figure looked up by its name in the file `acevis bench
  --json` wrote. The model and TSDF figures are docs/performance.md's (scripts/render_performance.py),
  the measurements of earlier runs whose files are not in the tree are in
  docs/history/performance-2026-12.md. Block ``webapp-latency`` (inline): the web app's imagine
  latency from the viewer rows of docs/results/bench.json.

--check: exit 1 when a committed file differs from a fresh render (naming the file and the block).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import markers as common_markers  # noqa: E402
from render_common import run_hardware, run_minutes, run_workers, with_block, write_or_check  # noqa: E402

RESULTS = ROOT / "docs" / "results"
README = ROOT / "README.md"
GUIDE = ROOT / "docs" / "guide.md"
TABLE1 = RESULTS / "table1"
CONFIRM = (RESULTS / "table1-mask-confirm",)
BENCH = RESULTS / "bench.json"
BENCH_EVAL = RESULTS / "bench_eval.json"


def markers(name: str) -> tuple[str, str]:
    return common_markers(name, "render_prose")


def config(folder: Path) -> dict:
    return json.loads((folder / "config.json").read_text())


def readme_blocks() -> str:
    t1, confirms = config(TABLE1), [config(f) for f in CONFIRM]
    for c in confirms:
        if sorted(c["policies"]) != ["ace-nbv", "top-view"]:
            raise SystemExit(f"render_prose: a confirmatory run compares {c['policies']}, not ace-nbv and top-view")
    first, more = confirms[0], confirms[1:]
    extra = "".join(f"; a replicate on {c['episodes']} more: `--seed-base {c['seed_base']}`" for c in more)
    start, end = markers("table1-run")
    run = "\n".join([
        start,
        f"The paper's simulation experiment at the paper's scale, {len(t1['policies'])} policies x {t1['episodes']} "
        "seeded scenes, the",
        f"learned grasp detector for every policy, the shipped calibrated checkpoints, {run_minutes(t1):.0f} minutes on "
        f"{run_hardware('render_prose', [t1, *confirms])} with {run_workers(t1)} (speed: docs/performance.md),",
        f"then a confirmatory run of ACE-NBV against one top-down view on {first['episodes']} fresh scenes",
        f"({run_minutes(first):.0f} minutes{extra}):",
        end,
    ])
    return run


def figures(path: Path) -> dict[tuple[str, str], float]:
    rows = json.loads(path.read_text())
    rows = rows["results"] if isinstance(rows, dict) else rows
    return {(r["area"], r["name"].strip()): float(r["value"]) for r in rows}


def num(x: float) -> str:
    """Three significant figures, thousands separated."""
    if abs(x) >= 100:
        return f"{x:,.0f}"
    return f"{x:.3g}"


def bench_block() -> str:
    b, e = figures(BENCH), figures(BENCH_EVAL)

    def get(src: dict, area: str, name: str) -> float:
        if (area, name) not in src:
            raise SystemExit(f"render_prose: no figure {area!r}: {name!r} in {BENCH if src is b else BENCH_EVAL}")
        return src[(area, name)]

    step = get(b, "record", "typical loop step, no sink (breyer-ig, 640x480)")
    share = {k: 100 * get(b, "record", f"{k}: step() on the loop thread") / step for k in ("mcap", "rerun")}
    threaded = get(b, "record", "both, threaded (make_sinks): step() on the loop thread")
    one, two = (get(e, "eval", f"episodes/hour, {k} (steady)") for k in ("1 worker", "2 workers"))
    rows = [
        ("SAPIEN depth render 640x480 (lavapipe, CPU) / open3d ray-casting fallback",
         f"{num(get(b, 'sim', 'depth render vulkan 640x480'))} ms / {num(get(b, 'sim', 'depth render raycast 640x480'))} ms",
         ""),
        ("IK per camera pose / floating-hand grasp trial / arm grasp execution",
         " / ".join(f"{num(get(b, 'sim', n))} ms" for n in ("IK per camera pose (8 rolls max)", "floating-hand grasp trial",
                                                           "arm grasp execution (plan + physics)")), ""),
        ("episode wall time, breyer-ig with the geometric detector",
         f"{num(get(b, 'loop', 'breyer-ig: episode wall time'))} s", "< 60 s"),
        (f"logging per step, MCAP / Rerun on the loop thread (a {num(step)} ms step; threaded sinks: "
         f"{num(threaded)} ms)", f"{share['mcap']:.1f} % / {share['rerun']:.1f} % of a step", "<= 10 %"),
        ("MCAP bytes per step / write rate",
         f"{num(get(b, 'record', 'mcap: bytes per step'))} MB / {num(get(b, 'record', 'mcap: write throughput'))} MB/s", ""),
        ("eval, episodes per hour 1 -> 2 workers (steady state)", f"{one:,.0f} -> {two:,.0f} ({two / one:.1f}x)", ">= 1.8x"),
        ("eval `--log all` (MCAP) vs `--log none`: wall over the run / recording CPU per episode (paired, "
         "in-process) / worker CPU, steady",
         " / ".join(f"{get(e, 'eval', n):.1f} %" for n in (
             "--log all --log-format mcap: slowdown vs none (wall)", "recording CPU / episode CPU, mcap (paired, in-process)",
             "--log all --log-format mcap: CPU overhead vs none")), "<= 10 %"),
    ]
    start, end = markers("bench-areas")
    return "\n".join([
        start,
        f"The other areas, from `acevis bench --only sim,loop,record --json` ([{BENCH.name}](results/{BENCH.name})) and "
        f"`--only eval` ([{BENCH_EVAL.name}](results/{BENCH_EVAL.name}); the files name no machine):",
        "",
        "| what | measured | target |",
        "|---|---:|---:|",
        *(f"| {w} | {m} |" + (f" {t} |" if t else "|") for w, m, t in rows),
        end,
    ])


def webapp_latency() -> str:
    """The web app's imagine latency, inline in the guide, from the viewer rows of bench.json."""
    b = figures(BENCH)

    def get(name: str) -> float:
        if ("viewer", name) not in b:
            raise SystemExit(f"render_prose: no figure 'viewer': {name!r} in {BENCH}")
        return b[("viewer", name)]

    click = get("imagine: click -> result text shown in the page")
    again = get("imagine one view, again on that step (decode + images)")
    first = get("imagine one view, first on a step (encode + decode + images)")
    load = get("machine load average at start (1 min)")
    start, end = markers("webapp-latency")
    return (f"{start}a click to the result shown in the page {num(click)} ms (median of 5 clicks, each on a new step, "
            f"so the step's TSDF is encoded on the click; load {load:.1f}); on the server one view imagined "
            f"{num(first)} ms the first time on a step, {num(again)} ms again{end}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    run = readme_blocks()
    texts = {README: README.read_text(), GUIDE: GUIDE.read_text()}
    for path, name, block in ((README, "table1-run", run),
                              (GUIDE, "bench-areas", bench_block()), (GUIDE, "webapp-latency", webapp_latency())):
        new = with_block(texts[path], *markers(name), block)
        if new is None:
            print(f"render_prose: {path} has no {' ... '.join(markers(name))} block", file=sys.stderr)
            return 2
        texts[path] = new
    return write_or_check("render_prose", list(texts.items()), args.check)


if __name__ == "__main__":
    raise SystemExit(main())
