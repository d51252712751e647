"""Render docs/results/table1-paper.md (Table 1 as the paper ran it, beside the shared-detector
table) and the README's block from the evaluation folders they come from.

    .venv/bin/python scripts/render_table1_paper.py [--check]

Reads docs/results/table1-paper/ (an `acevis eval --preset table1-paper` folder) and
docs/results/table1/ (the shipped shared-detector Table 1, `--preset table1`). Every number on the
page comes from those files or from the paper's Table 1 (copied below from ace-nbv.tex).
--check: exit 1 when the committed page or README block differ from a fresh render.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from acevis.eval.comparisons import failure_table, paired_comparison  # noqa: E402
from acevis.eval.loop_calibration import calibration_table, loop_calibration  # noqa: E402
from acevis.eval.metrics import summarize  # noqa: E402
from acevis.eval.report import markdown_table  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.eval.thresholds import rethreshold  # noqa: E402
from acevis.presets import TABLE1_POLICIES  # noqa: E402

RESULTS = ROOT / "docs" / "results"
PAPER_RUN = RESULTS / "table1-paper"
SHARED_RUN = RESULTS / "table1"
PAGE = RESULTS / "table1-paper.md"
README = ROOT / "README.md"
START, END = "<!-- table1-paper:start (scripts/render_table1_paper.py) -->", "<!-- table1-paper:end -->"

PAPER_Q_MIN = 0.9
"""The paper's abort threshold (active_grasp's and VGN's quality threshold)."""

PAPER_TABLE1: dict[str, tuple[float, float, float, float, float | None]] = {
    # the paper's Table 1 (simulation, PyBullet): SR, FR, AR, #Views, 2-Views SR
    "initial-view": (0.71, 0.07, 0.22, 1.00, None),
    "top-view": (0.79, 0.06, 0.15, 1.00, None),
    "fixed-traj": (0.77, 0.06, 0.17, 4.00, None),
    "breyer-ig": (0.81, 0.08, 0.11, 4.31, 0.77),
    "ace-nbv-no-geo-ray": (0.74, 0.08, 0.18, 2.54, 0.72),
    "ace-nbv-no-nvs": (0.80, 0.10, 0.10, 3.86, 0.75),
    "ace-nbv": (0.83, 0.07, 0.10, 2.97, 0.80),
}
"""The paper's Table 1 under our policy names (giga-nbv: not in it; the paper ran GIGA on the robot only)."""

DETECTOR = {"initial-view": "6-DoF", "top-view": "6-DoF", "fixed-traj": "6-DoF", "breyer-ig": "6-DoF",
            "giga-nbv": "6-DoF", "ace-nbv": "ACE", "ace-nbv-no-nvs": "ACE (w/o NVS)",
            "ace-nbv-no-geo-ray": "ACE (w/o C_geo, C_ray)"}


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]


def pct(x: float) -> str:
    return "N/A" if x != x else f"{100 * x:.1f} %"


def command_of(folder: Path) -> str:
    cfg = json.loads((folder / "config.json").read_text())
    runs = cfg.get("runs") or []
    return str(runs[0].get("command", "")) if runs else ""


def beside_paper(sums: dict, order: list[str]) -> str:
    lines = ["| policy | detector | SR [95 % CI] | paper SR | SR - paper | FR (paper) | AR (paper) | views (paper) | 2-Views SR (paper) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|"]
    for p in order:
        s = sums[p]
        ref = PAPER_TABLE1.get(p)
        if ref is None:
            lines.append(f"| {p} | {DETECTOR.get(p, '')} | {pct(s.sr.value)} [{pct(s.sr.lo)}, {pct(s.sr.hi)}] | - | - | "
                         f"{pct(s.fr.value)} | {pct(s.ar.value)} | {s.views.value:.2f} | {pct(s.sr2.value)} |")
            continue
        sr2 = "N/A" if ref[4] is None else pct(ref[4])
        lines.append(f"| {p} | {DETECTOR.get(p, '')} | {pct(s.sr.value)} [{pct(s.sr.lo)}, {pct(s.sr.hi)}] | {pct(ref[0])} | "
                     f"{100 * (s.sr.value - ref[0]):+.1f} pts | {pct(s.fr.value)} ({pct(ref[1])}) | "
                     f"{pct(s.ar.value)} ({pct(ref[2])}) | {s.views.value:.2f} ({ref[3]:.2f}) | {pct(s.sr2.value)} ({sr2}) |")
    return "\n".join(lines) + "\n"


def render() -> tuple[str, str]:
    run_rows = read_rows(PAPER_RUN / "episodes.csv")
    cfg = json.loads((PAPER_RUN / "config.json").read_text())
    t_max = int(cfg.get("t_max", 8))
    run_q_min = float(cfg["identity"]["loop"]["q_min"])
    rows, _ = rethreshold(run_rows, PAPER_Q_MIN, run_q_min)  # the paper's abort rule, from the same episodes
    order = [p for p in TABLE1_POLICIES if p in {r["policy"] for r in rows}]
    sums = {s.policy: s for s in summarize(rows, t_max, order)}
    exec_sums = {s.policy: s for s in summarize(run_rows, t_max, order)}
    n_seeds = len({r["seed"] for r in rows})
    shared = read_rows(SHARED_RUN / "episodes.csv")
    s_order = [p for p in TABLE1_POLICIES if p in {r["policy"] for r in shared}]
    s_sums = {s.policy: s for s in summarize(shared, 8, s_order)}
    ace, brey = sums["ace-nbv"], sums["breyer-ig"]
    c_b = paired_comparison(rows, "ace-nbv", "breyer-ig")
    c_t = paired_comparison(rows, "ace-nbv", "top-view")
    targets = []
    for p in order:
        ref = PAPER_TABLE1.get(p)
        if ref is not None and p != "ace-nbv":
            d = sums[p].sr.value - ref[0]
            targets.append((f"{p} within 8 points of the paper's SR ({pct(ref[0])})", f"{100 * d:+.1f} pts", abs(d) <= 0.08))
    targets += [
        ("breyer-ig SR >= 75 %", pct(brey.sr.value), brey.sr.value >= 0.75),
        ("FR <= 10 % for every policy", ", ".join(f"{p} {pct(sums[p].fr.value)}" for p in order if sums[p].fr.value > 0.10)
         or "all <= 10 %", all(sums[p].fr.value <= 0.10 for p in order)),
        ("ACE-NBV SR not lower than Breyer's (paired)",
         f"{100 * c_b.sr_difference:+.1f} pts, {c_b.reference_only} vs {c_b.other_only} scenes, p = {c_b.p_value:.3g}",
         not (c_b.sr_difference < 0 and c_b.p_value < 0.05)),
        ("ACE-NBV fewer views than Breyer's", f"{ace.views.value:.2f} vs {brey.views.value:.2f}", ace.views.value < brey.views.value),
        ("ACE-NBV higher 2-Views SR than Breyer's (paper 80 vs 77 %)", f"{pct(ace.sr2.value)} vs {pct(brey.sr2.value)}",
         ace.sr2.value > brey.sr2.value),
    ]
    cmd = command_of(PAPER_RUN) or "acevis eval --preset table1-paper --episodes 400 --workers 2 --out runs/table1-paper"
    page = f"""# Table 1 as the paper ran it: each baseline with its own detector

The shipped Table 1 ([table1.md](table1.md), `--preset table1`) gives every policy the same grasp
detector, ACE's network, whose grasps approach along the current camera's axis: it compares the
*views* policies choose, but a baseline that ends at a tilted view must also grasp from that tilt.
The paper's baselines are the systems their papers describe: Breyer's policy (active_grasp) detects
with VGN on the fused TSDF, with no tie to the camera. `--preset table1-paper` runs them that way:

- **initial-view, top-view, fixed-traj, breyer-ig, giga-nbv** grasp with the learned **6-DoF
  detector** ([acevis/core/grasp6d](../../acevis/core/grasp6d/), its card section in
  [CARD.md](../../acevis/core/model/CARD.md)): a GIGA-style network trained by `acevis train-6dof`
  on our labels, quality/rotation/width at any point, VGN's selection (Gaussian-smoothed quality,
  local maxima, the fingertip inside the target box), only grasps the arm can reach (active_grasp's
  IK filter: `reachable_only`).
- **breyer-ig** on active_grasp's candidate views (15 and 30 deg x 8 azimuths on a sphere of radius
  0.5 h + 0.3 m about the target), utility = normalised gain (active_grasp's cost is a constant),
  stop when the best gain is below 10 voxels.
- **ACE-NBV and its ablations** with the ACE network's own grasps and table1's stop rule.
- **The paper's abort rule**: an episode that ends without a grasp of quality >= 0.9 aborts (the
  paper's AR), one whose executed grasp fails is a failure (FR). The run itself uses q_min
  {run_q_min:g} (every episode executes its best grasp) and the table below re-reads it at 0.9
  (`acevis compare --q-min 0.9`; exact: q_min only decides whether the chosen grasp is executed);
  the second table is the run as it executed.

```
{cmd}
.venv/bin/python scripts/render_table1_paper.py      # this page and the README block
```

Deviations from active_grasp, all forced by discrete views: it integrates every frame at 4 Hz while
the arm moves and stops when the best grasp's quality is stable over 12 frames; here it plans from
discrete views, stops at q >= 0.9, at a gain below 10 voxels or after {t_max} views; its gain counts
rear-side voxels only (an artefact of its TSDF encoding), ours also counts unobserved ones, as the
paper describes; its VGN is replaced by our GIGA-style network, trained on our SAPIEN labels.

## Result at the paper's abort rule, q >= {PAPER_Q_MIN:g} ({len(rows)} episodes, {n_seeds} scenes, seeds from {min(int(r['seed']) for r in rows)})

{beside_paper(sums, order)}
Files: [table1-paper/](table1-paper/) (episodes.csv sha256 {sha(PAPER_RUN / 'episodes.csv')}). Wilson 95 %
intervals. The paper's numbers are PyBullet with VGN/GIGA weights of their own; ours SAPIEN with
networks trained here.

## The issue's targets, measured

| target | measured | met |
|---|---|---|
""" + "".join(f"| {t} | {m} | {'yes' if ok else '**no**'} |\n" for t, m, ok in targets) + f"""
## The same episodes as executed (q_min {run_q_min:g}: every episode grasps)

{beside_paper(exec_sums, order)}
## Beside it: the shared-detector table (`--preset table1`, the policy-only comparison)

{markdown_table(list(s_sums.values()))}
Every policy with ACE's view-tied grasps, q_min 0 ([table1.md](table1.md)).

## ACE-NBV against each policy, paired on the same scenes (exact McNemar)

| ace-nbv vs | shared | only ace-nbv | only other | SR difference | p |
|---|---:|---:|---:|---:|---:|
""" + "".join(
        f"| {p} | {c.n} | {c.reference_only} | {c.other_only} | {100 * c.sr_difference:+.1f} pts | {c.p_value:.3g} |\n"
        for p in order if p != "ace-nbv" for c in [paired_comparison(rows, "ace-nbv", p)]) + f"""
## Why episodes did not succeed

{failure_table(rows, order)}
## Calibration in the loop (executed grasps)

{calibration_table(loop_calibration(run_rows, order, n_boot=200))}"""
    block = "\n".join([
        START,
        f"**Table 1 as the paper ran it** ({n_seeds} scenes; each baseline with the learned 6-DoF detector, "
        f"ACE-NBV with its own grasps, abort below q {PAPER_Q_MIN:g}; [docs/results/table1-paper.md](docs/results/table1-paper.md)):",
        "",
        "| policy | SR [95 % CI] | views | paper SR, views |",
        "|---|---:|---:|---:|",
        *(f"| {p} | {pct(sums[p].sr.value)} [{pct(sums[p].sr.lo)}, {pct(sums[p].sr.hi)}] | {sums[p].views.value:.2f} | "
          + (f"{pct(PAPER_TABLE1[p][0])}, {PAPER_TABLE1[p][3]:.2f} |" if p in PAPER_TABLE1 else "- |") for p in order),
        "",
        f"ACE-NBV vs Breyer's {100 * c_b.sr_difference:+.1f} pts (p = {c_b.p_value:.2g}), vs top-view "
        f"{100 * c_t.sr_difference:+.1f} pts (p = {c_t.p_value:.2g}), paired; {ace.views.value:.2f} views against "
        f"{brey.views.value:.2f}.",
        END,
    ])
    return page, block


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    page, block = render()
    readme = README.read_text()
    if START not in readme or END not in readme:
        print(f"render_table1_paper: {README} has no {START} ... {END} block", file=sys.stderr)
        return 2
    new_readme = readme[: readme.index(START)] + block + readme[readme.index(END) + len(END):]
    if args.check:
        stale = [str(p) for p, want in ((PAGE, page), (README, new_readme)) if not p.exists() or p.read_text() != want]
        if stale:
            print("render_table1_paper: stale: " + ", ".join(stale) + " (run scripts/render_table1_paper.py)", file=sys.stderr)
            return 1
        return 0
    PAGE.write_text(page)
    README.write_text(new_readme)
    print(f"wrote {PAGE} and the README block")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
