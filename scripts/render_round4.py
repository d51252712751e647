"""Render docs/results/round4-push/README.md, the page of round 4 of the data rounds (labels whose
floating hand pushes through approach contacts, as the arm's execution does), from the files it comes
from:

- the arm check per approach tilt on the same 100 instances and views: docs/results/arm_check/ (the
  shipped network, with the oracle) and round4-push/arm_check/, round4-push/arm_check_clear/
  (`acevis scenes arm-check --checkpoint ... --oracle-from docs/results/arm_check [--clear-pregrasp]`);
- the 1,200 calibration sets, paired by (seed, set): docs/results/round1-rings60/calibration_samples.csv
  (the shipped network's) and round4-push/calibration_samples.csv, round4-push/calibration.json;
- the loop on Table 1's 400 scenes: docs/results/table1-r1/outcomes.csv (round 1, shipped before) and
  round4-push/table1/outcomes.csv; the confirmatory run declared beforehand:
  docs/results/table1-r4-confirm/ (DECLARED.md, outcomes.csv);
- round 4's line of checkpoints/rounds/ledger.jsonl (seeds, held-out metrics).

outcomes.csv is the per-episode core of an eval folder's episodes.csv (policy, seed, outcome, n_views,
executed_quality, exec_reason; the full file's sha256 in the page), written by

    .venv/bin/python scripts/render_round4.py --outcomes runs/table1-r4 docs/results/round4-push/table1

    .venv/bin/python scripts/render_round4.py [--check]

--check: exit 1 when the committed page differs from a fresh render.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import pct, write_or_check  # noqa: E402

from acevis.eval.comparisons import mcnemar_exact, paired_comparison  # noqa: E402
from acevis.eval.metrics import wilson  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.train.arm_check import TiltRow, check_command, paired_tilts, read_arm_rows, tilt_rows  # noqa: E402

RESULTS = ROOT / "docs" / "results"
HERE = RESULTS / "round4-push"
PAGE = HERE / "README.md"
SHIPPED_ARM = RESULTS / "arm_check"
SHIPPED_CAL = RESULTS / "round1-rings60" / "calibration_samples.csv"
SHIPPED_T1 = RESULTS / "table1-r1" / "outcomes.csv"
"""Round 1's Table 1 (shipped before round 4; its episodes.csv left the tree, sha256 beside it)."""
CONFIRM = RESULTS / "table1-r4-confirm"
LEDGER = ROOT / "checkpoints" / "rounds" / "ledger.jsonl"
OUTCOME_COLUMNS = ["policy", "seed", "outcome", "n_views", "executed_quality", "exec_reason"]
TARGETS = {45.0: 0.75, 60.0: 0.65}
"""Issue 27's targets for the arm's success with the model's best grasp, by tilt."""



def ci(k: int, n: int) -> str:
    w = wilson(k, n)
    return f"{pct(w.value)} [{100 * w.lo:.1f}, {100 * w.hi:.1f}]"


def write_outcomes(run: Path, dest: Path) -> None:
    """dest/outcomes.csv from run/episodes.csv, and its sha256 beside it."""
    src = run / "episodes.csv"
    dest.mkdir(parents=True, exist_ok=True)
    with src.open() as f, (dest / "outcomes.csv").open("w", newline="") as g:
        w = csv.DictWriter(g, fieldnames=OUTCOME_COLUMNS, extrasaction="ignore")
        w.writeheader()
        w.writerows(csv.DictReader(f))
    (dest / "episodes.csv.sha256").write_text(f"{hashlib.sha256(src.read_bytes()).hexdigest()}  episodes.csv\n")


def ledger_round(n: int) -> dict:
    lines = [json.loads(x) for x in LEDGER.read_text().splitlines() if x.strip()]
    return next(d for d in lines if d["round"] == n and d.get("variant", "ace_nbv") == "ace_nbv")


def failures(t: TiltRow) -> str:
    """The arm's failures with the model's grasps of one tilt, most frequent first."""
    return ", ".join(f"{k} {v}" for k, v in t.model_reasons.most_common()) or "-"


def arm_section() -> list[str]:
    shipped = read_arm_rows(SHIPPED_ARM / "arm_check.csv")
    r4 = read_arm_rows(HERE / "arm_check" / "arm_check.csv")
    clear = read_arm_rows(HERE / "arm_check_clear" / "arm_check.csv")
    oracle = {t.ring: t for t in tilt_rows(shipped)}
    pr4 = {t.ring: t for t in paired_tilts(r4, shipped)}
    pcl = {t.ring: t for t in paired_tilts(clear, shipped)}
    why = {t.ring: t for t in tilt_rows(r4)}
    why_clear = {t.ring: t for t in tilt_rows(clear)}
    out = ["## Side grasps by approach tilt (the arm check: the same instances and views)", "",
           f"{len({r['seed'] for r in r4})} fresh packed scenes; per tilt, the network's best reachable grasp from one view "
           "of that ring (TSDF of the initial view and that view), executed by the arm; the oracle is the "
           "floating hand's (a grasp from that side exists). Paired against round 1's network (shipped before round 4) on the very same "
           "views (exact McNemar). *+ clear pre-grasp*: the same network, only grasps whose pre-grasp arm is clear "
           "of the fused map (`--clear-pregrasp`).", "",
           "```", check_command(HERE.relative_to(ROOT) / "arm_check"), check_command(HERE.relative_to(ROOT) / "arm_check_clear"),
           "```", "",
           "| tilt (deg) | oracle | round 1 | round 4 | round 4 - round 1 (only r4 / only r1, p) | "
           "round 4 + clear pre-grasp | its - round 1 (p) | target | the arm's failures, round 4 -> + clear pre-grasp |",
           "|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for ring in sorted(pr4):
        a, c, o = pr4[ring], pcl[ring], oracle[ring]
        tgt = TARGETS.get(ring)
        met = "" if tgt is None else (f">= {pct(tgt)}: " + ("met" if c.a_ok / c.n >= tgt or a.a_ok / a.n >= tgt else
                                                            f"missed by {100 * (tgt - max(a.a_ok, c.a_ok) / a.n):.0f} pts"))
        out.append(f"| {ring:g} | {pct(o.with_grasp / o.instances)} | {pct(a.b_ok / a.n)} | **{pct(a.a_ok / a.n)}** | "
                   f"{100 * (a.a_ok - a.b_ok) / a.n:+.1f} ({a.only_a} / {a.only_b}, p = {a.p:.2g}) | {pct(c.a_ok / c.n)} | "
                   f"{100 * (c.a_ok - c.b_ok) / c.n:+.1f} (p = {c.p:.2g}) | {met} | {failures(why[ring])} -> {failures(why_clear[ring])} |")
    n = sum(t.n for t in pr4.values())
    a_ok, b_ok = sum(t.a_ok for t in pr4.values()), sum(t.b_ok for t in pr4.values())
    oa, ob = sum(t.only_a for t in pr4.values()), sum(t.only_b for t in pr4.values())
    c_ok = sum(t.a_ok for t in pcl.values())
    ca, cb = sum(t.only_a for t in pcl.values()), sum(t.only_b for t in pcl.values())
    out.append(f"| all | | {pct(b_ok / n)} | **{pct(a_ok / n)}** | {100 * (a_ok - b_ok) / n:+.1f} ({oa} / {ob}, p = "
               f"{mcnemar_exact(oa, ob):.2g}) | {pct(c_ok / n)} | {100 * (c_ok - b_ok) / n:+.1f} (p = {mcnemar_exact(ca, cb):.2g}) | | |")
    return out


def calibration_section() -> list[str]:
    new = {(r["seed"], r["set"]): r for r in csv.DictReader((HERE / "calibration_samples.csv").open())}
    old = {(r["seed"], r["set"]): r for r in csv.DictReader(SHIPPED_CAL.open())}
    keys = sorted(new.keys() & old.keys())
    if any(new[k]["view_tilt_deg"] != old[k]["view_tilt_deg"] for k in keys):
        raise SystemExit("render_round4: the calibration sets differ in their views: not paired")
    by: dict[object, list[int]] = defaultdict(lambda: [0, 0, 0, 0, 0])
    for k in keys:
        a, b = new[k]["arm_success"] == "1", old[k]["arm_success"] == "1"
        for key in (float(old[k]["view_tilt_deg"]), "all"):
            x = by[key]
            x[0] += 1
            x[1] += a
            x[2] += b
            x[3] += a and not b
            x[4] += b and not a
    cal = json.loads((HERE / "calibration.json").read_text())
    c, rep = cal["calibration"], cal["report"]
    out = ["## Executed grasps on the 1,200 calibration sets (paired with round 1's network's)", "",
           f"The detector's best grasp executed by the arm on the same {len(keys):,} observation sets of the 300 calibration "
           "scenes (seeds 500000-500299; the initial view plus 0-2 views, the last from a ring drawn uniformly), "
           "by the tilt of the grasp's view:", "",
           "```", "acevis calibrate --checkpoint checkpoints/rounds/ace_nbv_r4.pt --scenes 300 --centre-sampling surface "
           "--out runs/calib_r4 --write checkpoints/rounds/ace_nbv_r4_calibrated.pt", "```", "",
           "| tilt (deg) | sets | round 1 | round 4 | only round 4 / only round 1 | exact McNemar p |",
           "|---:|---:|---:|---:|---:|---:|"]
    for key in sorted(by, key=lambda k: (isinstance(k, str), k)):
        n, a, b, oa, ob = by[key]
        label = key if isinstance(key, str) else f"{key:g}"
        out.append(f"| {label} | {n} | {pct(b / n)} | **{pct(a / n)}** | {oa} / {ob} | {mcnemar_exact(oa, ob):.2g} |")
    out += ["", f"Calibrated like round 1 (Platt with a quadratic view term): a = {c['a']:.2f}, b = {c['b']:.2f}, "
            f"c = {c['c']:.2f}, c2 = {c['c2']:.2f}; cross-validated ECE {rep['cv_ece_raw']:.3f} raw -> "
            f"**{rep['cv_ece_calibrated']:.3f}** calibrated (a perfectly calibrated model: p95 "
            f"{rep['cv_ece_perfectly_calibrated_p95']:.3f}), log loss {rep['cv_log_loss_calibrated']:.3f}. "
            f"The floating hand lifts {pct(rep['hand_success_rate'])} of these grasps, the arm {pct(rep['success_rate'])}."]
    return out


def outcomes(path: Path) -> dict[tuple[str, str], dict[str, str]]:
    rows = read_rows(path) if path.name == "episodes.csv" else list(csv.DictReader(path.open()))
    return {(r["policy"], r["seed"]): r for r in rows}


def loop_rows(run: dict, ref: dict | None, title: str) -> list[str]:
    pols = list(dict.fromkeys(p for p, _ in run))
    out = [title, "", "| policy | episodes | SR [95 %] | views | round 1's SR, same scenes | "
           "only round 4 / only round 1 | exact McNemar p |", "|---|---:|---:|---:|---:|---:|---:|"]
    for pol in pols:
        seeds = [s for p, s in run if p == pol]
        ok = [run[(pol, s)]["outcome"] == "success" for s in seeds]
        views = sum(int(run[(pol, s)]["n_views"]) for s in seeds) / len(seeds)
        if ref is not None:
            ok0 = [ref[(pol, s)]["outcome"] == "success" for s in seeds]
            oa = sum(a and not b for a, b in zip(ok, ok0, strict=True))
            ob = sum(b and not a for a, b in zip(ok, ok0, strict=True))
            tail = f"{pct(sum(ok0) / len(ok0))} | {oa} / {ob} | {mcnemar_exact(oa, ob):.2g} |"
        else:
            tail = "- | - | - |"
        out.append(f"| {pol} | {len(seeds)} | {ci(sum(ok), len(ok))} | {views:.2f} | {tail}")
    if {"ace-nbv", "top-view"} <= set(pols):
        c = paired_comparison(list(run.values()), "ace-nbv", "top-view")
        out += ["", f"ace-nbv against top-view (round 4 for both), paired on {c.n} scenes: "
                f"**{100 * c.sr_difference:+.1f} points** ({c.reference_only} / {c.other_only}, exact McNemar "
                f"p = {c.p_value:.2g})."]
    return out


def confirm_section() -> list[str]:
    declared = (CONFIRM / "DECLARED.md").read_text().splitlines()[0].lstrip("# ")
    path = CONFIRM / "outcomes.csv"
    if not path.exists():
        return ["## The confirmatory run on 800 fresh scenes", "", f"{declared}: [DECLARED.md](../table1-r4-confirm/DECLARED.md); "
                "not run yet."]
    c = paired_comparison(list(outcomes(path).values()), "ace-nbv", "top-view")
    n, oa, ob, d, p = c.n, c.reference_only, c.other_only, c.sr_difference, c.p_value
    # the paired difference's normal interval: var = (b + c - (b - c)^2 / n) / n^2
    half = 1.96 * ((oa + ob - (oa - ob) ** 2 / n) ** 0.5) / n
    verdict = "met" if d >= 0.06 and p < 0.01 else f"**missed** (by {100 * (0.06 - d):.1f} points)" if d < 0.06 else "**missed** (p)"
    sha = (CONFIRM / "episodes.csv.sha256").read_text().split()[0][:12] if (CONFIRM / "episodes.csv.sha256").exists() else "?"
    return ["## The confirmatory run on 800 fresh scenes (declared before it ran)", "",
            "[DECLARED.md](../table1-r4-confirm/DECLARED.md): ace-nbv above top-view by >= 6 points, p < 0.01.", "",
            f"On {n} scenes (seeds from 1010000): ace-nbv {ci(c.both + oa, n)}, top-view {ci(c.both + ob, n)}: "
            f"**{100 * d:+.1f} points [{100 * (d - half):+.1f}, {100 * (d + half):+.1f}]**, {oa} / {ob}, exact McNemar "
            f"p = {p:.2g}. The hypothesis: {verdict}. Files: [table1-r4-confirm/](../table1-r4-confirm/) "
            f"(episodes.csv sha256 {sha}...)."]


def render() -> str:
    led = ledger_round(4)
    ho = led["held_out"]
    lines = ["# Round 4: labels that push through approach contacts, as the arm does (shipped 2026-12-24)", "",
             "The arm check ([table1.md](../table1.md#side-grasps-by-approach-tilt)) "
             "named the model, not the arm, for the failures from the side, and found the datagen labels stricter than "
             "the arm: their floating hand fails on any contact on the way in, the arm pushes on. Round 4 relabels with "
             "a hand that pushes on (`acevis datagen --approach-contact push`) and fine-tunes round 3 on it:", "",
             "```", "APPROACH=push bash scripts/data_round.sh    # round 4: datagen + 1,500 fine-tune steps + held-out", "```", "",
             f"Data: {led['seeds'][1] - led['seeds'][0] + 1} new scenes (seeds {led['seeds'][0]}-{led['seeds'][1]}), "
             f"{led['steps']:,} steps from `{led['init']}`, best step {led['step']:,}; on the round's own held-out scenes "
             f"(push labels, {ho['best']['val_samples']:,} samples) AUC {ho['init']['auc']:.3f} before -> "
             f"**{ho['best']['auc']:.3f}** after, imagined depth L1 {100 * ho['best']['depth_l1_unseen_target_m']:.2f} cm. "
             "The checkpoint (gitignored) is recorded in [docs/history/checkpoints.md](../../history/checkpoints.md).", ""]
    lines += arm_section() + [""] + calibration_section() + [""]
    lines += loop_rows(outcomes(HERE / "table1" / "outcomes.csv"), outcomes(SHIPPED_T1),
                       "## In the loop: Table 1's 400 scenes (`--preset table1`, round 4 calibrated for both policies)")
    lines += ["", "```", "acevis eval --preset table1 --policies top-view,ace-nbv --episodes 400 --workers 2 --out runs/table1-r4 "
              "--policy-arg checkpoint=checkpoints/rounds/ace_nbv_r4_calibrated.pt", "```", ""]
    lines += confirm_section()
    lines += ["", "## Shipped", "",
              "With the ablations through the same round (`VARIANT=ace_nbv_no_nvs bash scripts/data_round.sh` and "
              "`ace_nbv_no_geo_ray`; same seeds, data and steps), calibrated the same way, round 4's three models are "
              "the shipped ones since 2026-12-24: `ROUND=4 CONFIRM=0 bash scripts/ship_round.sh` evaluated them in the "
              "whole Table 1 ([table1.md](../table1.md)), and the [model card](../../../acevis/core/model/CARD.md) "
              "describes them."]
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed page differs from a fresh render")
    ap.add_argument("--outcomes", nargs=2, metavar=("RUN", "DEST"), help="write DEST/outcomes.csv from RUN/episodes.csv")
    args = ap.parse_args()
    if args.outcomes:
        write_outcomes(Path(args.outcomes[0]), Path(args.outcomes[1]))
        return 0
    return write_or_check("render_round4", [(PAGE, render())], args.check)


if __name__ == "__main__":
    raise SystemExit(main())
