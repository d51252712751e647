"""Render docs/results/table1-paper.md (Table 1 as the paper ran it, beside the shared-detector
table) and the README's block from the evaluation folders they come from.

    .venv/bin/python scripts/render_table1_paper.py [--check]

Reads docs/results/table1-paper/ (an `acevis eval --preset table1-paper` folder) and
docs/results/table1/ (the shipped shared-detector Table 1, `--preset table1`). Every number on the
page comes from those files or from the paper's Table 1 (copied below from ace-nbv.tex).
--check: exit 1 when the committed page or README block differ from a fresh render.
"""

from __future__ import annotations

import csv
import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import checkpoints_used, page_and_readme_main, pct  # noqa: E402

from acevis.eval.comparisons import failure_table, paired_comparison  # noqa: E402
from acevis.eval.loop_calibration import calibration_table, loop_calibration  # noqa: E402
from acevis.eval.metrics import summarize  # noqa: E402
from acevis.eval.report import markdown_table  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.eval.thresholds import q_min_at_abort_rate, rethreshold, sweep_table  # noqa: E402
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


def executed_success(rows: list[dict], policy: str) -> tuple[int, float]:
    """(grasps executed in physics, the share that lifted the target) of one policy's rows."""
    ex = [r for r in rows if r["policy"] == policy and r["outcome"] in ("success", "failure")]
    return len(ex), (sum(r["outcome"] == "success" for r in ex) / len(ex) if ex else float("nan"))


def reading(run_rows: list[dict], rows: list[dict], sums: dict, exec_sums: dict, order: list[str]) -> str:
    """What the two tables say, every number from the rows."""
    base = [p for p in order if DETECTOR.get(p) == "6-DoF"]
    ace = [p for p in order if p.startswith("ace-nbv")]

    def span(ps: list[str], d: dict) -> str:
        vals = [d[p].sr.value for p in ps]
        return f"{pct(min(vals))}-{pct(max(vals))}" if vals else "-"
    lines = []
    ex = {p: executed_success(run_rows, p) for p in order}
    lines.append(
        f"- **As executed** (every episode grasps), the 6-DoF baselines reach {span(base, exec_sums)} and ACE-NBV's "
        f"variants {span(ace, exec_sums)}. The baselines' executed grasps lift the target "
        + ", ".join(f"{p} {pct(ex[p][1])} of {ex[p][0]}" for p in base)
        + "; ACE-NBV's " + ", ".join(f"{p} {pct(ex[p][1])}" for p in ace)
        + " (the shared-detector table, below, compares the views alone).")
    ab = {p: sums[p].ar.value for p in order}
    lines.append(
        f"- **At the paper's abort rule** (q >= {PAPER_Q_MIN:g}; the baselines on the 6-DoF network's raw scale, ACE on "
        f"its calibrated one) the aborts are " + ", ".join(f"{p} {pct(ab[p])}" for p in order)
        + " (the paper: 10-22 %); failures " + ", ".join(f"{p} {pct(sums[p].fr.value)}" for p in order) + ".")
    return "\n".join(lines) + "\n"


def detector_groups(order: list[str]) -> dict[str, list[str]]:
    """Policies by the detector (quality scale) they grasp with: '6-DoF' and 'ACE' (its variants)."""
    return {"6-DoF": [p for p in order if DETECTOR.get(p) == "6-DoF"],
            "ACE": [p for p in order if DETECTOR.get(p, "").startswith("ACE")]}


def at_paper_abort_rate(run_rows: list[dict], run_q_min: float, order: list[str],
                        seeds: set[str] | None = None) -> tuple[list[dict], dict[str, tuple[float, float, float]]]:
    """The paper's rule on each detector's own scale: one q_min per detector, at which its policies
    in the paper's table abort as often on average as the paper's did (``seeds``: fit on those
    scenes only). Returns the re-read rows of every policy and, per detector, (q_min, its mean abort
    rate, the paper's)."""
    out: list[dict] = []
    fitted: dict[str, tuple[float, float, float]] = {}
    for det, ps in detector_groups(order).items():
        in_paper = [p for p in ps if p in PAPER_TABLE1]
        if not in_paper:
            continue
        target = sum(PAPER_TABLE1[p][2] for p in in_paper) / len(in_paper)
        fit = [[r for r in run_rows if r["policy"] == p and (seeds is None or r["seed"] in seeds)] for p in in_paper]
        q, ar = q_min_at_abort_rate(fit, run_q_min, target)
        fitted[det] = (q, ar, target)
        out += rethreshold([r for r in run_rows if r["policy"] in ps], q, run_q_min)[0]
    return out, fitted


def abort_rate_section(run_rows: list[dict], run_q_min: float, t_max: int, order: list[str]
                       ) -> tuple[str, list[dict], dict[str, tuple[float, float, float]]]:
    """The page's section on the paper's rule at the paper's abort rate, its rows and thresholds."""
    rows, fitted = at_paper_abort_rate(run_rows, run_q_min, order)
    sums = {s.policy: s for s in summarize(rows, t_max, order)}
    seeds = sorted({r["seed"] for r in run_rows}, key=int)
    halves = [set(seeds[0::2]), set(seeds[1::2])]
    half_fits = []
    for k, fit_on in enumerate(halves):
        _, f = at_paper_abort_rate(run_rows, run_q_min, order, fit_on)
        other = halves[1 - k]
        held = {}
        for det, (q, _, target) in f.items():
            ps = [p for p in detector_groups(order)[det] if p in PAPER_TABLE1]
            rr = rethreshold([r for r in run_rows if r["policy"] in ps and r["seed"] in other], q, run_q_min)[0]
            held[det] = (q, sum(r["outcome"] == "aborted" for r in rr) / max(len(rr), 1), target)
        half_fits.append(held)
    thr = "; ".join(f"{det} network q_min {q:.2f} (its policies abort {pct(ar)} on average, the paper's {pct(t)})"
                    for det, (q, ar, t) in fitted.items())
    check = "; ".join(
        f"{det}: fitted on one half of the scenes q_min {half_fits[0][det][0]:.2f} / {half_fits[1][det][0]:.2f}, "
        f"abort rate on the other half {pct(half_fits[0][det][1])} / {pct(half_fits[1][det][1])}" for det in fitted)
    text = "\n".join([
        "## The paper's rule on each network's own scale: one threshold per detector at the paper's abort rate", "",
        f"The paper aborts below q {PAPER_Q_MIN:g} on VGN's scale, where 10-22 % of its episodes abort; on our "
        "networks' scales the same number aborts far more (above). Here each detector gets one threshold, the "
        "one at which the policies grasping with it abort, on average, as often as theirs did in the paper "
        f"(`acevis.eval.thresholds.q_min_at_abort_rate`, re-read from the same episodes): {thr}. The abort rates "
        "then match by construction (on average per detector, not per policy); what this compares with the "
        "paper is how often the executed grasps fail, and how the policies rank at equal selectivity. "
        f"The thresholds are fitted on these scenes; fitted on half of them: {check}.", "",
        beside_paper(sums, order)])
    return text, rows, fitted


CLEAR_RUN = RESULTS / "table1-paper-clear"
"""The 6-DoF baselines again with ``--clear-pregrasp`` (outcomes.csv: the per-episode core)."""


def clear_section(run_rows: list[dict]) -> str:
    """The baselines with the pre-grasp clearance check beside the same scenes without it (outcomes.csv)."""
    from acevis.eval.metrics import mcnemar_exact, wilson

    with (CLEAR_RUN / "outcomes.csv").open() as f:
        clear = list(csv.DictReader(f))
    base = {(r["policy"], r["seed"]): r["outcome"] == "success" for r in run_rows}
    lines = ["| policy | SR [95 % CI] | FR | AR | SR without the check | only with / only without | exact McNemar p |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for p in dict.fromkeys(r["policy"] for r in clear):
        rr = [r for r in clear if r["policy"] == p]
        n = len(rr)
        ok = [r["outcome"] == "success" for r in rr]
        ok0 = [base[(p, r["seed"])] for r in rr]
        b = sum(a and not c for a, c in zip(ok, ok0, strict=True))
        c = sum(a and not x for x, a in zip(ok, ok0, strict=True))
        w = wilson(sum(ok), n)
        fr = sum(r["outcome"] == "failure" for r in rr) / n
        ar = sum(r["outcome"] == "aborted" for r in rr) / n
        lines.append(f"| {p} | {pct(w.value)} [{pct(w.lo)}, {pct(w.hi)}] | {pct(fr)} | {pct(ar)} | {pct(sum(ok0) / n)} "
                     f"| {b} / {c} | {mcnemar_exact(b, c):.2g} |")
    cmd = command_of(CLEAR_RUN)
    return "\n".join([
        "## The baselines with a pre-grasp clearance check (`--clear-pregrasp`, not the paper's rule)", "",
        "The same scenes, each baseline keeping only grasps whose pre-grasp arm is clear of the fused map (as a motion "
        "planner's known-obstacle check; the paper counts a collision at the pre-grasp as a failure). Collisions become "
        "aborts; files: [table1-paper-clear/](table1-paper-clear/) (per-episode outcomes; `episodes.csv` sha256 beside "
        "them).", "", "```", cmd, "```", "", *lines, ""])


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
    e_b = paired_comparison(run_rows, "ace-nbv", "breyer-ig")
    e_t = paired_comparison(run_rows, "ace-nbv", "top-view")
    def targets_of(sm: dict, rws: list[dict]) -> list[tuple[str, str, bool]]:
        out = []
        for p in order:
            ref = PAPER_TABLE1.get(p)
            if ref is not None and p != "ace-nbv":
                d = sm[p].sr.value - ref[0]
                out.append((f"{p} within 8 points of the paper's SR ({pct(ref[0])})", f"{100 * d:+.1f} pts", abs(d) <= 0.08))
        cb = paired_comparison(rws, "ace-nbv", "breyer-ig")
        a, b = sm["ace-nbv"], sm["breyer-ig"]
        out += [
            ("breyer-ig SR >= 75 %", pct(b.sr.value), b.sr.value >= 0.75),
            ("FR <= 10 % for every policy", ", ".join(f"{p} {pct(sm[p].fr.value)}" for p in order if sm[p].fr.value > 0.10)
             or "all <= 10 %", all(sm[p].fr.value <= 0.10 for p in order)),
            ("ACE-NBV SR not lower than Breyer's (paired)",
             f"{100 * cb.sr_difference:+.1f} pts, {cb.reference_only} vs {cb.other_only} scenes, p = {cb.p_value:.3g}",
             not (cb.sr_difference < 0 and cb.p_value < 0.05)),
            ("ACE-NBV fewer views than Breyer's", f"{a.views.value:.2f} vs {b.views.value:.2f}", a.views.value < b.views.value),
            ("ACE-NBV higher 2-Views SR than Breyer's (paper 80 vs 77 %)", f"{pct(a.sr2.value)} vs {pct(b.sr2.value)}",
             a.sr2.value > b.sr2.value),
        ]
        return out

    ar_text, ar_rows, ar_fit = abort_rate_section(run_rows, run_q_min, t_max, order)
    ar_sums = {s.policy: s for s in summarize(ar_rows, t_max, order)}
    t_paper, t_exec, t_ar = targets_of(sums, rows), targets_of(exec_sums, run_rows), targets_of(ar_sums, ar_rows)
    target_rows = "".join(f"| {t} | {m} | {'yes' if ok else '**no**'} | {m2} | {'yes' if ok2 else '**no**'} "
                          f"| {m3} | {'yes' if ok3 else '**no**'} |\n"
                          for (t, m, ok), (_, m2, ok2), (_, m3, ok3) in zip(t_paper, t_exec, t_ar, strict=True))
    sweep = sweep_table([(p, [r for r in run_rows if r["policy"] == p], run_q_min, "latest") for p in order],
                        [0.0, 0.5, 0.7, 0.8, 0.9])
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
  0.9 on our networks' scales aborts far more than on VGN's, so a third reading gives each network
  one threshold at the paper's abort rate; the last table is the run as it executed.

```
{cmd}
.venv/bin/python scripts/render_table1_paper.py      # this page and the README block
```

Deviations from active_grasp, all forced by discrete views: it integrates every frame at 4 Hz while
the arm moves and stops when the best grasp's quality is stable over 12 frames; here it plans from
discrete views, stops at q >= 0.9, at a gain below 10 voxels or after {t_max} views; its gain counts
rear-side voxels only (an artefact of its TSDF encoding), ours also counts unobserved ones, as the
paper describes; its VGN is replaced by our GIGA-style network, trained on our SAPIEN labels. Not
forced by discrete views: no grasp centre where the map saw free space in front of a surface (VGN
keeps a free band there because its grasp frame's origin is at the palm; ours is between the pads,
so a centre there closes on air: `centre_free_tsdf`, every learned detector, also ACE's).

## Result at the paper's abort rule, q >= {PAPER_Q_MIN:g} ({len(rows)} episodes, {n_seeds} scenes, seeds from {min(int(r['seed']) for r in rows)})

{beside_paper(sums, order)}
Files: [table1-paper/](table1-paper/) (episodes.csv sha256 {sha(PAPER_RUN / 'episodes.csv')}; checkpoints:
{checkpoints_used(run_rows)}). Wilson 95 %
intervals. The paper's numbers are PyBullet with VGN/GIGA weights of their own; ours SAPIEN with
networks trained here.

## The issue's targets, measured

| target | at q >= {PAPER_Q_MIN:g} | met | as executed (q_min {run_q_min:g}) | met | at the paper's abort rate (below) | met |
|---|---|---|---|---|---|---|
""" + target_rows + f"""
SR (share aborted) had the run used each q_min (`acevis compare docs/results/table1-paper --q-min 0,0.5,0.7,0.8,0.9`;
the 6-DoF baselines' raw scale, ACE's calibrated one):

{sweep}
{ar_text}
## The same episodes as executed (q_min {run_q_min:g}: every episode grasps)

{beside_paper(exec_sums, order)}
{clear_section(run_rows)}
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
## Calibration in the loop (executed grasps, as run)

{calibration_table(loop_calibration(run_rows, order, n_boot=200))}
## Reading it

{reading(run_rows, rows, sums, exec_sums, order)}"""
    ar6 = [sums[p].ar.value for p in order if DETECTOR.get(p) == "6-DoF"]
    e_ar = paired_comparison(ar_rows, "ace-nbv", "breyer-ig")
    block = "\n".join([
        START,
        f"**Table 1 as the paper ran it** ({n_seeds} scenes; each baseline with the learned 6-DoF detector, "
        "ACE-NBV with its own grasps; [docs/results/table1-paper.md](docs/results/table1-paper.md)):",
        "",
        f"| policy | detector | SR, every episode grasps [95 % CI] | SR, abort below q {PAPER_Q_MIN:g} "
        "| SR (FR), at the paper's abort rate | views | paper SR (FR), views |",
        "|---|---|---:|---:|---:|---:|---:|",
        *(f"| {p} | {DETECTOR.get(p, '')} | {pct(exec_sums[p].sr.value)} [{pct(exec_sums[p].sr.lo)}, {pct(exec_sums[p].sr.hi)}] | "
          f"{pct(sums[p].sr.value)} | {pct(ar_sums[p].sr.value)} ({pct(ar_sums[p].fr.value)}) | {exec_sums[p].views.value:.2f} | "
          + (f"{pct(PAPER_TABLE1[p][0])} ({pct(PAPER_TABLE1[p][1])}), {PAPER_TABLE1[p][3]:.2f} |" if p in PAPER_TABLE1 else "- |")
          for p in order),
        "",
        f"Every episode grasping, ACE-NBV vs Breyer's {100 * e_b.sr_difference:+.1f} pts (p = {e_b.p_value:.2g}), vs "
        f"top-view {100 * e_t.sr_difference:+.1f} pts (p = {e_t.p_value:.2g}), paired, in {exec_sums['ace-nbv'].views.value:.2f} "
        f"views against {exec_sums['breyer-ig'].views.value:.2f}. At the paper's threshold {pct(min(ar6))}-{pct(max(ar6))} "
        f"of the 6-DoF baselines' episodes abort (the paper: 11-22 %; the page has the sweep); with one threshold per "
        "network at which its policies abort as often as the paper's (" + ", ".join(
            f"{det} q {q:.2f}" for det, (q, _, _) in ar_fit.items()) + f"), ACE-NBV vs Breyer's "
        f"{100 * e_ar.sr_difference:+.1f} pts (p = {e_ar.p_value:.2g}).",
        END,
    ])
    return page, block


def main() -> int:
    return page_and_readme_main("render_table1_paper", __doc__, render, PAGE, README, START, END)


if __name__ == "__main__":
    raise SystemExit(main())
