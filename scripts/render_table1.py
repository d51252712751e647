"""Render the shared-detector Table 1 wherever it is shown, from the evaluation folders it comes from:
the README's table, the headline table of docs/results/table1.md and the model card's evaluation
(its table and the Table-1 paragraph).

    .venv/bin/python scripts/render_table1.py [--check]

Reads docs/results/table1/ (`acevis eval --preset table1`, 8 policies x 400 scenes: episodes.csv,
config.json), the two confirmatory runs docs/results/table1-confirm/ and table1-confirm2/ (their
episodes.csv left the tree: the SRs come from each run's table.csv, the paired counts from each
run's compare.md, summed, and are checked against table1-confirm2/compare_pooled_1600.md), and the
shipped checkpoints' calibration metadata (acevis/core/model/weights/*.pt). The paper's columns are
the paper's Table 1 of scripts/render_table1_paper.py (PAPER_TABLE1, copied from ace-nbv.tex).

The card's evaluation table keeps, as committed, the rows no file in the tree holds the data of
(the held-out AUC and depth of round 1, executed success by tilt): rows whose first cell is one of
ROWS below are rendered, the others pass through. The two ablation p-values of the card's paragraph
(paired on calibration samples that are not in the tree) are ABLATION_P below.
--check: exit 1 when a committed file differs from a fresh render.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import re
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import with_block, write_or_check  # noqa: E402
from render_table1_paper import PAPER_TABLE1  # noqa: E402

from acevis.eval.comparisons import mcnemar_exact  # noqa: E402
from acevis.eval.loop_calibration import loop_calibration  # noqa: E402
from acevis.eval.metrics import Z95, summarize  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.presets import TABLE1_POLICIES  # noqa: E402

RESULTS = ROOT / "docs" / "results"
RUN = RESULTS / "table1"
CONFIRM = (RESULTS / "table1-confirm", RESULTS / "table1-confirm2")
POOLED = RESULTS / "table1-confirm2" / "compare_pooled_1600.md"
WEIGHTS = ROOT / "acevis" / "core" / "model" / "weights"
README = ROOT / "README.md"
PAGE = RESULTS / "table1.md"
CARD = ROOT / "acevis" / "core" / "model" / "CARD.md"
START, END = "<!-- table1:start (scripts/render_table1.py) -->", "<!-- table1:end -->"
CARD_START, CARD_END = "<!-- table1-eval:start (scripts/render_table1.py) -->", "<!-- table1-eval:end -->"

README_NAMES = {"breyer-ig": "Breyer's information gain", "ace-nbv-no-geo-ray": "ACE-NBV w/o C_geo, C_ray",
                "ace-nbv-no-nvs": "ACE-NBV w/o view synthesis", "ace-nbv": "ACE-NBV",
                "giga-nbv": "GIGA's next view (giga-nbv)"}
PAGE_NAMES = {"breyer-ig": "Breyer's (breyer-ig)", "ace-nbv-no-geo-ray": "w/o C_geo and C_ray",
              "ace-nbv-no-nvs": "w/o novel view synthesis", "ace-nbv": "Ours (ace-nbv)"}
CARD_NAMES = {"ace-nbv-no-nvs": "w/o novel view synthesis", "ace-nbv-no-geo-ray": "w/o C_geo and C_ray",
              "breyer-ig": "Breyer's information gain"}
CARD_OTHERS = ("top-view", "giga-nbv", "ace-nbv-no-nvs", "ace-nbv-no-geo-ray", "breyer-ig")
"""The policies the card's paragraph names after ace-nbv, in its order."""

ABLATION_P = {"ace_nbv_no_nvs": "0.043", "ace_nbv_no_geo_ray": "0.005"}
"""Exact McNemar p of the full model's executed grasps against each ablation's on the same 1,200
calibration sets (the per-sample files of that calibration are not in the tree; the success rates are
the checkpoints' own metadata)."""

PARA_LINES = 6
"""The card's Table-1 paragraph had 7 lines; the block's start marker took the blank line under "## Evaluation",
its end marker one more: in 6 the card stays at its 150."""

BLOCK_START = re.compile(r"^(?:[-+*](?:\s|$)|\d+[.)](?:\s|$)|#|>|\||=+\s*$)")

ROWS = ("executed grasps succeed", "calibration: cross-validated ECE", "calibration in the loop")
"""The first cells of the card's evaluation rows that are rendered here."""


def pct(x: float) -> str:
    return "N/A" if x != x else f"{100 * x:.1f} %"


def ci(iv) -> str:
    return f"{pct(iv.value)} [{100 * iv.lo:.1f}, {100 * iv.hi:.1f}]"


def paper_pct(x: float | None) -> str:
    return "N/A" if x is None else f"{100 * x:.0f} %"


def shared_table() -> tuple[dict, list[str], int]:
    """The 400-scene run's summaries (from its episodes), their order and the episodes per policy."""
    rows = read_rows(RUN / "episodes.csv")
    t_max = int(json.loads((RUN / "config.json").read_text()).get("t_max", 8))
    order = [p for p in TABLE1_POLICIES if p in {r["policy"] for r in rows}]
    sums = {s.policy: s for s in summarize(rows, t_max, order)}
    ns = {s.n for s in sums.values()}
    if len(ns) != 1:
        raise SystemExit(f"render_table1: policies of {RUN} ran different numbers of episodes: {sorted(ns)}")
    return sums, order, ns.pop()


def table_rows(sums: dict, order: list[str], names: dict[str, str], fr: bool) -> list[str]:
    """One Markdown row per policy, the paper's columns beside ours (ace-nbv in bold)."""
    out = []
    for p in order:
        s, ref = sums[p], PAPER_TABLE1.get(p)
        name, ours = names.get(p, p), ci(s.sr)
        paper = ["(real robot only)", "", ""] if ref is None else [paper_pct(ref[0]), f"{ref[3]:.2f}", paper_pct(ref[4])]
        if p == "ace-nbv":
            name, ours, paper[0] = f"**{name}**", f"**{ours}**", f"**{paper[0]}**"
        cells = [name, paper[0], ours] + ([pct(s.fr.value)] if fr else []) + [
            paper[1], f"{s.views.value:.2f}", paper[2], pct(s.sr2.value)]
        out.append(" ".join(f"| {c}" if c else "|" for c in cells) + " |")
    return out


def paired_counts(md: Path, other: str = "top-view") -> tuple[int, int, int]:
    """(shared seeds, only ace-nbv, only ``other``) from a compare.md's paired table."""
    text = md.read_text()
    part = text[text.index("against each run"):]
    m = re.search(rf"^\| {re.escape(other)} \| (\d+) \| (\d+) \| (\d+) \| (\d+) \| (\d+) \|", part, re.M)
    if m is None:
        raise SystemExit(f"render_table1: no paired row for {other} in {md}")
    return int(m[1]), int(m[3]), int(m[4])


def confirm_pooled() -> dict:
    """The two confirmatory runs pooled: SRs from their table.csv, paired counts from their compare.md."""
    k: dict[str, int] = {}
    n: dict[str, int] = {}
    for folder in CONFIRM:
        with (folder / "table.csv").open() as f:
            for r in csv.DictReader(f):
                n[r["policy"]] = n.get(r["policy"], 0) + int(r["n"])
                k[r["policy"]] = k.get(r["policy"], 0) + round(float(r["sr"]) * int(r["n"]))
    shared, b, c = (sum(x) for x in zip(*(paired_counts(f / "compare.md") for f in CONFIRM), strict=True))
    sr = {p: k[p] / n[p] for p in n}
    d = (b - c) / shared
    half = Z95 * math.sqrt(b + c - (b - c) ** 2 / shared) / shared  # Wald interval of a paired difference
    # the pooled comparison committed beside the runs must say the same
    pooled = POOLED.read_text()
    if paired_counts(POOLED) != (shared, b, c) or any(
            f"| {p} | {n[p]} | {pct(sr[p])} [" not in pooled for p in ("ace-nbv", "top-view")):
        raise SystemExit(f"render_table1: {POOLED} disagrees with the runs' table.csv / compare.md")
    return {"n": shared, "ace": sr["ace-nbv"], "top": sr["top-view"], "d": d, "lo": d - half, "hi": d + half,
            "p": mcnemar_exact(b, c)}


def checkpoint_calibration(name: str) -> dict:
    import torch

    obj = torch.load(WEIGHTS / f"{name}.pt", map_location="cpu", weights_only=False)
    return obj["calibration"]["info"]


def card_block(sums: dict, n: int, committed: str) -> str:
    cal = checkpoint_calibration("ace_nbv")
    abl = {k: checkpoint_calibration(k) for k in ABLATION_P}
    rows = read_rows(RUN / "episodes.csv")
    loop = next(c for c in loop_calibration([r for r in rows if r["policy"] == "ace-nbv"], ["ace-nbv"])
                if c.policy == "ace-nbv")
    lo, hi = cal["cv_ece_calibrated_ci95"]
    rendered = {
        ROWS[0]: f"| {ROWS[0]}, the detector's best grasp tried with the Panda arm | {cal['samples']:,} observation sets "
                 f"of the {cal['scenes']} calibration scenes | **{pct(cal['success_rate'])}** |",
        ROWS[1]: f"| {ROWS[1]}, raw -> calibrated [95 %] | the same | {cal['cv_ece_raw']:.3f} -> "
                 f"**{cal['cv_ece_calibrated']:.3f}** [{lo:.3f}, {hi:.3f}] (perfectly calibrated: p95 "
                 f"{cal['cv_ece_perfectly_calibrated_p95']:.3f}) |",
        ROWS[2]: f"| {ROWS[2]}: ECE of ace-nbv's executed grasps | {loop.n} grasps of Table 1 | {loop.ece:.3f} (mean q "
                 f"{loop.mean_q:.3f}, success {pct(loop.success)}; noise floor p95 {loop.noise_floor_p95:.3f}) |",
    }
    old = committed[committed.index(CARD_START) + len(CARD_START):committed.index(CARD_END)].strip("\n")
    table = []
    for line in old.splitlines():
        if not line.startswith("|"):
            break
        key = next((k for k in ROWS if line.startswith(f"| {k}")), None)
        table.append(rendered.pop(key) if key in rendered else line)
    table += rendered.values()  # a rendered row the committed table lacks goes last
    a, cf = sums["ace-nbv"], confirm_pooled()
    others = ", ".join(f"{CARD_NAMES.get(p, p)} {pct(sums[p].sr.value)}" for p in CARD_OTHERS)
    ab = "; ".join(f"{pct(abl[k]['success_rate'])} {w}, p = {ABLATION_P[k]}"
                   for k, w in (("ace_nbv_no_nvs", "w/o NVS"), ("ace_nbv_no_geo_ray", "w/o C_geo and C_ray")))
    para = (
        f"Table 1 (`--preset table1`, {n} scenes per policy, the learned detector for every policy; "
        f"[docs/results/table1.md](../../../docs/results/table1.md)): **ace-nbv {ci(a.sr)} in {a.views.value:.2f} "
        f"views** (the paper: {paper_pct(PAPER_TABLE1['ace-nbv'][0])}, {PAPER_TABLE1['ace-nbv'][3]:.2f}), {others}. "
        f"On {cf['n']:,} fresh scenes declared beforehand: **ace-nbv {pct(cf['ace'])} against one top-down view's "
        f"{pct(cf['top'])}, {100 * cf['d']:+.1f} points [{100 * cf['lo']:+.1f}, {100 * cf['hi']:+.1f}], "
        f"p = {cf['p']:.1g}**. On the same {cal['samples']:,} calibration sets the full model's grasps beat both "
        f"ablations' ({ab}; exact McNemar).")
    return "\n".join([CARD_START, *table, "", *wrap(para, PARA_LINES), CARD_END])


def wrap(text: str, max_lines: int) -> list[str]:
    """``text`` in at most ``max_lines`` lines, none of which Markdown would read as a list, heading,
    quote or table row."""
    for width in range(128, 100, -1):
        lines = textwrap.wrap(text, width=width, break_long_words=False, break_on_hyphens=False)
        if len(lines) <= max_lines and not any(BLOCK_START.match(line) for line in lines):
            return lines
    raise SystemExit(f"render_table1: the card's paragraph does not fit in {max_lines} lines")


def render(card_text: str) -> tuple[str, str, str]:
    """(README block, table1.md block, card block)."""
    sums, order, n = shared_table()
    readme = "\n".join([
        START,
        f"| Policy | SR (paper) | SR (acevis, N = {n}, 95 % interval) | #Views (paper) | #Views (acevis) "
        "| 2-Views SR (paper) | 2-Views SR (acevis) |",
        "|---|---:|---:|---:|---:|---:|---:|",
        *table_rows(sums, order, README_NAMES, fr=False),
        END,
    ])
    page = "\n".join([
        START,
        f"### Table 1 (N = {n} per policy, 95 % Wilson intervals)",
        "",
        "| Policy | SR (paper) | SR (acevis) | FR (acevis) | #Views (paper) | #Views (acevis) | 2-Views SR (paper) "
        "| 2-Views SR (acevis) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
        *table_rows(sums, order, PAGE_NAMES, fr=True),
        END,
    ])
    return readme, page, card_block(sums, n, card_text)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    texts = {p: p.read_text() for p in (README, PAGE, CARD)}
    if CARD_START not in texts[CARD] or CARD_END not in texts[CARD]:
        print(f"render_table1: {CARD} has no {CARD_START} ... {CARD_END} block", file=sys.stderr)
        return 2
    readme, page, card = render(texts[CARD])
    wanted = []
    for path, (start, end, block) in ((README, (START, END, readme)), (PAGE, (START, END, page)),
                                      (CARD, (CARD_START, CARD_END, card))):
        new = with_block(texts[path], start, end, block)
        if new is None:
            print(f"render_table1: {path} has no {start} ... {end} block", file=sys.stderr)
            return 2
        wanted.append((path, new))
    return write_or_check("render_table1", wanted, args.check)


if __name__ == "__main__":
    raise SystemExit(main())
