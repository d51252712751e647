"""Render the shared-detector Table 1 wherever it is shown, from the evaluation folders it comes from:
the README's table, the headline table of docs/results/table1.md and the model card's evaluation
(its table and the Table-1 paragraph).

    .venv/bin/python scripts/render_table1.py [--check]

Also the per-tilt section of docs/results/table1.md, the card's per-tilt row and the arm check's own page
(ARM_CHECK/arm_check.md), from ARM_CHECK/arm_check.csv (`acevis scenes arm-check --view-oracle` of the shipped
network), and the same with the view chosen by imagined quality (ARM_CHECK_IMAGINED).

Reads docs/results/table1/ (`acevis eval --preset table1`, 8 policies x 400 scenes: episodes.csv,
config.json), the declared confirmatory run(s) of CONFIRM (their episodes.csv left the tree: the
SRs come from each run's table.csv, the paired counts from each run's compare.md, summed over the
runs and checked against POOLED where several are pooled), and the
shipped checkpoints' calibration metadata (acevis/core/model/weights/*.pt). The paper's columns are
the paper's Table 1 of scripts/render_table1_paper.py (PAPER_TABLE1, copied from ace-nbv.tex).

The card's evaluation table: rows whose first cell is one of ROWS below are rendered, any other
row passes through as committed. The held-out rows (grasp-quality AUC, imagined depth) come from the
tracked ledger checkpoints/rounds/ledger.jsonl (`scripts/data_round.sh`): the line of the full model
whose data hash, step, starting checkpoint and validation AUC are the shipped checkpoint's own
(`read_metadata(...)["meta"]`, checked here), its ``held_out.best`` (`acevis train --evaluate` on
every sample of the round's held-out scenes: 2,406 in round 1). The checkpoint's own ``meta.metrics``
disagree (AUC 0.941, depth 1.14 cm) because they are the trainer's validation on at most 200 of
those samples (``val_max_samples``), the figure it picked the best step by; the ledger's is the full
held-out set, measured after training, so it is the one shown. Both are of the network before
calibration (the shipped file's ``calibrated_from_sha256``).

The ablations' paired comparison in the card's paragraph (the full model's executed grasps against
each ablation's on the same 1,200 calibration sets, exact McNemar) is computed from the per-sample
files of that calibration, docs/results/round1-rings60/calibration_samples*.csv (`acevis calibrate`,
commit 8e0af2f), checked against the shipped checkpoints' calibration metadata (their sample counts
and success rates, and the fitted map in calibration*.json).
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

from render_common import (  # noqa: E402
    markers,
    pct,
    run_hardware,
    run_minutes,
    run_workers,
    shipped_round,
    with_block,
    write_or_check,
)
from render_table1_paper import PAPER_TABLE1  # noqa: E402

from acevis.eval.comparisons import mcnemar_exact  # noqa: E402
from acevis.eval.loop_calibration import loop_calibration  # noqa: E402
from acevis.eval.metrics import Z95, summarize  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.presets import TABLE1_POLICIES  # noqa: E402

RESULTS = ROOT / "docs" / "results"
RUN = RESULTS / "table1"
CONFIRM = (RESULTS / "table1-mask-confirm",)
"""The declared confirmatory run(s) of the shipped model: ace-nbv against top-view on fresh scenes
(several folders are pooled; round 1's two runs: docs/results/table1-confirm/, table1-confirm2/)."""
PAPER_RULE_CONFIRM = RESULTS / "table1-paperrule-confirm"
"""The declared confirmatory run read at the paper's abort rule (DECLARED.md there): outcomes.csv."""
ACE_6DOF = RESULTS / "table1-ace-6dof-mask"
"""ACE-NBV's views with the 6-DoF network's grasps on Table 1's first scenes (outcomes.csv, config.json)."""
PAPER_RULE_Q_MINS = (0.9, 0.4, 0.0)
"""Its declared readings: the paper's q 0.9 (primary), the paper's mean abort rate, the preset's q_min 0."""
POOLED: Path | None = None
"""A pooled comparison committed beside several confirmatory runs (checked against them), if any."""
WEIGHTS = ROOT / "acevis" / "core" / "model" / "weights"
README = ROOT / "README.md"
PAGE = RESULTS / "table1.md"
CARD = ROOT / "acevis" / "core" / "model" / "CARD.md"
START, END = "<!-- table1:start (scripts/render_table1.py) -->", "<!-- table1:end -->"
CARD_START, CARD_END = "<!-- table1-eval:start (scripts/render_table1.py) -->", "<!-- table1-eval:end -->"
TILT_START, TILT_END = "<!-- arm-check:start (scripts/render_table1.py) -->", "<!-- arm-check:end -->"

README_NAMES = {"breyer-ig": "Breyer's information gain", "ace-nbv-no-geo-ray": "ACE-NBV w/o C_geo, C_ray",
                "ace-nbv-no-nvs": "ACE-NBV w/o view synthesis", "ace-nbv": "ACE-NBV",
                "giga-nbv": "GIGA's next view (giga-nbv)"}
PAGE_NAMES = {"breyer-ig": "Breyer's (breyer-ig)", "ace-nbv-no-geo-ray": "w/o C_geo and C_ray",
              "ace-nbv-no-nvs": "w/o novel view synthesis", "ace-nbv": "Ours (ace-nbv)"}
CARD_NAMES = {"ace-nbv-no-nvs": "w/o novel view synthesis", "ace-nbv-no-geo-ray": "w/o C_geo and C_ray",
              "breyer-ig": "Breyer's information gain"}
CARD_OTHERS = ("top-view", "giga-nbv", "ace-nbv-no-nvs", "ace-nbv-no-geo-ray", "breyer-ig")
"""The policies the card's paragraph names after ace-nbv, in its order."""

ABLATIONS = ("ace_nbv_no_nvs", "ace_nbv_no_geo_ray")
"""The shipped ablation checkpoints the card's paragraph compares the full model with."""
CAL_RUN = RESULTS / "round4-push"
"""The shipped checkpoints' calibration (`acevis calibrate`): calibration{,_no_nvs,_no_geo_ray}.json and
calibration_samples*.csv, one row per observation set with the arm's outcome."""

PARA_LINES = 6
"""The card's Table-1 paragraph had 7 lines; the block's start marker took the blank line under "## Evaluation",
its end marker one more: in 6 the card stays at its 150."""

BLOCK_START = re.compile(r"^(?:[-+*](?:\s|$)|\d+[.)](?:\s|$)|#|>|\||=+\s*$)")

ROWS = ("executed grasps succeed", "calibration: cross-validated ECE", "calibration in the loop",
        "... by approach tilt", "grasp-quality AUC", "imagined-depth L1")
"""The first cells of the card's evaluation rows that are rendered here."""
ARM_CHECK = RESULTS / "arm_check_view32"
"""`acevis scenes arm-check --view-oracle --view-copies 32` of the shipped network (round 1's: docs/results/arm_check/;
without the view oracle: arm_check_mask/, the same oracle and model columns) (the per-tilt row: the oracle, the
oracle of the model's own view, the model's top-1 and the arm's execution)."""
ARM_CHECK_BUDGET = RESULTS / "arm_check_view"
"""The same check with a quarter of the view oracle's budget (8 tries of the model's view): does the oracle grow with it?"""
ARM_CHECK_IMAGINED = RESULTS / "arm_check_imagined32"
"""The same check with each ring's view chosen by the network's imagined grasp quality (``--view-choice imagined``)."""
ARM_CHECK_REPLICATE = RESULTS / "arm_check_replicate"
"""The declared replicate of the random-against-imagined comparison on new instances (random/, imagined/)."""
REPLICATE_DECLARED = "e8669a7"
"""The commit that declared the replicate before it ran (its bar: the imagined view ahead at 60 deg, p < 0.01)."""
SIDE_TARGETS = {45.0: 0.75, 60.0: 0.65}
"""Issue 27's arm success targets for the best grasp from a view of that tilt."""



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


def paired_half_width(b: int, c: int, n: int) -> float:
    """Half width of the 95 % Wald interval of a paired SR difference (b, c discordant of n pairs)."""
    return Z95 * math.sqrt(b + c - (b - c) ** 2 / n) / n


def confirm_pooled() -> dict:
    """The confirmatory runs pooled: SRs from their table.csv, paired counts from their compare.md."""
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
    half = paired_half_width(b, c, shared)
    # the pooled comparison committed beside the runs must say the same
    pooled = POOLED.read_text() if POOLED is not None else None
    if POOLED is not None and pooled is not None and (paired_counts(POOLED) != (shared, b, c) or any(
            f"| {p} | {n[p]} | {pct(sr[p])} [" not in pooled for p in ("ace-nbv", "top-view"))):
        raise SystemExit(f"render_table1: {POOLED} disagrees with the runs' table.csv / compare.md")
    return {"n": shared, "ace": sr["ace-nbv"], "top": sr["top-view"], "d": d, "lo": d - half, "hi": d + half,
            "p": mcnemar_exact(b, c)}


def paper_rule_confirm() -> dict[float, dict] | None:
    """ace-nbv against top-view in the paper-rule confirmatory run, at each declared q_min (None if absent):
    shared scenes, SRs, the paired difference with its Wald interval, exact McNemar p."""
    from acevis.eval.comparisons import paired_comparison
    from acevis.eval.thresholds import rethreshold

    path = PAPER_RULE_CONFIRM / "outcomes.csv"
    if not path.exists():
        return None
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out = {}
    for q in PAPER_RULE_Q_MINS:
        rr, _ = rethreshold(rows, q, 0.0)
        c = paired_comparison(rr, "ace-nbv", "top-view")
        b, k, n = c.reference_only, c.other_only, c.n
        half = paired_half_width(b, k, n)
        sr = {p: sum(r["outcome"] == "success" for r in rr if r["policy"] == p) / n for p in ("ace-nbv", "top-view")}
        out[q] = {"n": n, "ace": sr["ace-nbv"], "top": sr["top-view"], "d": c.sr_difference, "lo": c.sr_difference - half,
                  "hi": c.sr_difference + half, "p": c.p_value, "b": b, "c": k}
    return out


def ace_6dof_text(rows: list[dict]) -> str:
    """The bullet on ACE-NBV's views with the 6-DoF network's grasps, paired with its own grasps (RUN's rows)."""
    from acevis.eval.comparisons import paired_comparison

    with (ACE_6DOF / "outcomes.csv").open() as f:
        other = {r["seed"]: r for r in csv.DictReader(f) if r["policy"] == "ace-nbv"}
    own = {r["seed"]: r for r in rows if r["policy"] == "ace-nbv" and r["seed"] in other}
    n = len(own)
    ok_o = {s: own[s]["outcome"] == "success" for s in own}
    ok_x = {s: other[s]["outcome"] == "success" for s in own}
    pc = paired_comparison([*own.values(), *(dict(other[s], policy="6dof") for s in own)], "6dof", "ace-nbv")
    b, c = pc.reference_only, pc.other_only
    v_x = sum(float(other[s]["n_views"]) for s in own) / n
    v_o = sum(float(own[s]["n_views"]) for s in own) / n
    cfg = json.loads((ACE_6DOF / "config.json").read_text())
    cmd, t_max = cfg["runs"][0]["command"], int(cfg["t_max"])
    return (f"- **ACE-NBV's views with the 6-DoF network's grasps** (`{cmd}`; files in "
            f"[{ACE_6DOF.name}/]({ACE_6DOF.name}/)): on the first {n} of these scenes {pct(sum(ok_x.values()) / n)} in "
            f"{v_x:.2f} views, against its own grasps {pct(sum(ok_o.values()) / n)} in {v_o:.2f} views on the same scenes "
            f"({b} / {c}, p = {pc.p_value:.2g}); the 6-DoF network's calibrated quality seldom reaches the stop "
            f"rule's 0.9, so {sum(float(other[s]['n_views']) >= t_max for s in own)} of the {n} episodes looked until the "
            f"{t_max}-view limit. `make demo` runs ACE-NBV with its own grasps.")


def paper_rule_text() -> str:
    """One sentence on the paper-rule confirmatory run ('' before it ran)."""
    pr = paper_rule_confirm()
    if pr is None:
        return ""
    a, z = pr[0.9], pr[0.0]
    with (PAPER_RULE_CONFIRM / "outcomes.csv").open() as f:
        cal = loop_calibration(list(csv.DictReader(f)), ["ace-nbv"], n_boot=200)[0]
    met = a["d"] >= 0.06 and a["p"] < 0.01
    return (f" Under the paper's abort rule (q 0.9, ACE's calibrated quality), on another {a['n']:,} fresh scenes declared "
            f"beforehand ([table1-paperrule-confirm/](table1-paperrule-confirm/DECLARED.md)): ace-nbv {pct(a['ace'])}, "
            f"top-view {pct(a['top'])}, {100 * a['d']:+.1f} points [{100 * a['lo']:+.1f}, {100 * a['hi']:+.1f}] "
            f"({a['b']} / {a['c']}, p = {a['p']:.2g}; the declared bar of +6, p < 0.01: {'met' if met else 'missed'}); "
            f"the same episodes with every grasp executed {100 * z['d']:+.1f} points (p = {z['p']:.2g}), at q 0.4 (the "
            f"paper's abort rate) {100 * pr[0.4]['d']:+.1f} (p = {pr[0.4]['p']:.2g}). Calibration in the loop there: "
            f"ace-nbv's executed grasps ECE {cal.ece:.3f} against a noise floor of {cal.noise_floor_p95:.3f} (mean quality "
            f"{cal.mean_q:.3f}, success {pct(cal.success)}): "
            + ("within it." if cal.ece <= cal.noise_floor_p95 else
               f"above it, {'over' if cal.mean_q > cal.success else 'under'}confident on fresh scenes."))


def checkpoint_calibration(name: str) -> dict:
    """The calibration report a shipped checkpoint carries (read safely: weights_only, hashes checked)."""
    return checkpoint_calibration_map(name)["info"]


CARD_INLINE = ("cal-raw-ece", "cal-platt", "cal-tilt")
"""Inline blocks of the card's Calibration and Limitations text (from the shipped checkpoint's calibration
and its calibration samples, by the grasp view's tilt)."""


def card_inline() -> dict[str, str]:
    """Each inline block's text, keyed by name (markers: ``<!-- NAME:start (scripts/render_table1.py) -->``)."""
    cal = checkpoint_calibration_map("ace_nbv")
    info = cal["info"]
    rows = list(csv.DictReader((CAL_RUN / "calibration_samples.csv").open()))

    def rate(tilt: float) -> float:
        rr = [r for r in rows if float(r["view_tilt_deg"]) == tilt]
        return sum(r["arm_success"] == "1" for r in rr) / len(rr)

    return {"cal-raw-ece": f"{info['cv_ece_raw']:.3f}",
            "cal-platt": f"a = {cal['a']:.2f}, b = {cal['b']:.2f}, c = {cal['c']:.2f}, c2 = {cal['c2']:.2f}",
            "cal-tilt": f"{100 * rate(60.0):.0f} % at 60 deg against {100 * rate(0.0):.0f} %"}


def held_out_rows() -> dict[str, str]:
    """The card's AUC and imagined-depth rows from the shipped round's ledger line."""
    d = shipped_round("render_table1")
    best = d["held_out"]["best"]
    data = (f"round {d['round']}'s held-out scenes (`acevis train --evaluate`, "
            f"[ledger](../../../checkpoints/rounds/ledger.jsonl)), {best['val_samples']:,} samples")
    depth_cm = 100 * best["depth_l1_unseen_target_m"]
    return {
        ROWS[4]: f"| {ROWS[4]} (target >= 0.90) | {data} | **{best['auc']:.3f}** (top-1 {pct(best['top1'])}, "
                 f"oracle {pct(best['top1_oracle'])}) |",
        ROWS[5]: f"| {ROWS[5]}, unseen views, inside the target bbox (target <= 1 cm) | the same | {depth_cm:.2f} cm"
                 f"{' (missed)' if depth_cm > 1.0 else ''} |",
    }


def ablation_pairs() -> dict[str, tuple[float, int, int]]:
    """Per ablation (its arm success rate, sets only the full model's grasp succeeded on, sets only the
    ablation's did) from the calibration's per-sample files, checked against the checkpoints."""
    def outcomes(suffix: str, ck: str) -> dict[tuple[str, str], bool]:
        path = CAL_RUN / f"calibration_samples{suffix}.csv"
        with path.open() as f:
            out = {(r["seed"], r["set"]): r["arm_success"] == "1" for r in csv.DictReader(f)}
        info = checkpoint_calibration(ck)
        fitted = json.loads((CAL_RUN / f"calibration{suffix}.json").read_text())["calibration"]
        shipped = {k: v for k, v in checkpoint_calibration_map(ck).items() if k != "info"}
        if (len(out) != info["samples"] or abs(sum(out.values()) / len(out) - info["success_rate"]) > 1e-12
                or {k: v for k, v in fitted.items() if k != "info"} != shipped):
            raise SystemExit(f"render_table1: {path} is not the calibration of the shipped {ck}.pt")
        return out

    full = outcomes("", "ace_nbv")
    res = {}
    for ck in ABLATIONS:
        other = outcomes(ck.removeprefix("ace_nbv"), ck)
        if other.keys() != full.keys():
            raise SystemExit(f"render_table1: {ck}'s calibration sets are not the full model's")
        b = sum(full[k] and not other[k] for k in full)
        c = sum(other[k] and not full[k] for k in full)
        res[ck] = (sum(other.values()) / len(other), b, c)
    return res


def checkpoint_calibration_map(name: str) -> dict:
    """The calibration a shipped checkpoint carries (read safely, hashes checked)."""
    from acevis.core.model.checkpoint import read_metadata

    return read_metadata(WEIGHTS / f"{name}.pt")["calibration"]


def card_block(sums: dict, n: int, committed: str) -> str:
    cal = checkpoint_calibration("ace_nbv")
    abl = ablation_pairs()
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
    rendered[ROWS[3]] = tilt_row()
    rendered.update(held_out_rows())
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
    ab = "; ".join(f"{pct(abl[k][0])} {w}, {abl[k][1]} / {abl[k][2]}, p = {mcnemar_exact(abl[k][1], abl[k][2]):.2g}"
                   for k, w in (("ace_nbv_no_nvs", "w/o NVS"), ("ace_nbv_no_geo_ray", "w/o C_geo and C_ray")))
    para = (
        f"Table 1 (`--preset table1`, {n} scenes per policy, the learned detector for every policy; "
        f"[docs/results/table1.md](../../../docs/results/table1.md)): **ace-nbv {ci(a.sr)} in {a.views.value:.2f} "
        f"views** (the paper: {paper_pct(PAPER_TABLE1['ace-nbv'][0])}, {PAPER_TABLE1['ace-nbv'][3]:.2f}), {others}. "
        f"On {cf['n']:,} fresh scenes declared beforehand: **ace-nbv {pct(cf['ace'])} against one top-down view's "
        f"{pct(cf['top'])}, {100 * cf['d']:+.1f} points [{100 * cf['lo']:+.1f}, {100 * cf['hi']:+.1f}], "
        f"p = {cf['p']:.2g}**. Executed grasps on the {cal['samples']:,} calibration sets: full model "
        f"{pct(cal['success_rate'])}, {ab} (only full / only ablation, exact McNemar; "
        f"[per set](../../../{CAL_RUN.relative_to(ROOT)}/)).")
    return "\n".join([CARD_START, *table, "", *wrap(para, PARA_LINES), CARD_END])


def tilt_row() -> str:
    """The card's per-tilt row from docs/results/arm_check/arm_check.csv."""
    from acevis.eval.metrics import wilson
    from acevis.train.arm_check import read_arm_rows, tilt_rows

    rows = read_arm_rows(ARM_CHECK / "arm_check.csv")
    tilts = tilt_rows(rows)

    def series(vals: list[float]) -> str:
        return " / ".join(f"{100 * v:.0f}" for v in vals) + " %"

    n = len({r["seed"] for r in rows})
    model = series([wilson(t.model_arm, t.instances).value for t in tilts])
    oracle = series([wilson(t.with_grasp, t.instances).value for t in tilts])
    own = series([t.view_with / t.instances for t in tilts])
    arm = series([t.arm_ok / t.arm_n if t.arm_n else float("nan") for t in tilts])
    chosen = tilt_rows(read_arm_rows(ARM_CHECK_IMAGINED / "arm_check.csv"))
    angles = " / ".join(f"{t.ring:g}" for t in tilts)
    return (f"| {ROWS[3]} {angles} deg ([`acevis scenes arm-check`](../../../{ARM_CHECK.relative_to(ROOT)}/arm_check.md)) | "
            f"{n} fresh scenes | the model's best grasp from a random view of that tilt, executed by the arm: **{model}**; "
            f"from the ring's view it imagines best: **{series([t.model_arm / t.instances for t in chosen])}**; a "
            f"grasp exists from the ring (floating-hand oracle): {oracle}, from the random view itself: {own}; the arm lifts "
            f"{arm} of the floating hand's own successful grasps |")


def tilt_section() -> tuple[str, str, str]:
    """(table1.md's per-tilt block, ARM_CHECK/arm_check.md, ARM_CHECK_IMAGINED/arm_check.md) from the arm
    checks' CSVs."""
    from acevis.train.arm_check import arm_check_page, check_command, read_arm_rows

    rows = read_arm_rows(ARM_CHECK / "arm_check.csv")
    command = check_command(ARM_CHECK.relative_to(ROOT), ROOT)
    report = arm_check_page(ARM_CHECK.relative_to(ROOT), ROOT)
    chosen_page = arm_check_page(ARM_CHECK_IMAGINED.relative_to(ROOT), ROOT)
    paired = report.find("## The model's best grasp, ")  # the page's comparison with its oracle_from model
    tables = report[report.index("## The same grasps"):paired if paired >= 0 else None].replace("## ", "#### ")
    block = "\n".join([
        TILT_START,
        "### Side grasps by approach tilt",
        "",
        "The arm executes side grasps; a random view of a steep ring often has none; the view ACE's network imagines best "
        f"does. Is it the arm, the model or the view that fails from the side? Per approach tilt, on {len({r['seed'] for r in rows})} "
        "fresh packed scenes (the "
        "evaluation's instances of seeds outside every table): the labeller's floating hand tries grasps from rings of "
        "views (the physics oracle), the Panda arm executes up to four of its successful grasps per ring from the very "
        "same settled state, and the ACE network's best reachable grasp from one view of the ring (TSDF of the "
        "initial view and that view, 640x480 with the evaluation's noise) is tried by both. The oracle's column "
        "counts one view at 0 deg against eight at the other tilts, so it undercounts top-down grasps. The last "
        "table asks the oracle of the very view the model was given (`--view-oracle`).",
        "",
        "```",
        command,
        "```",
        "",
        tables.rstrip("\n"),
        "",
        *imagined_table(rows),
        "",
        confident_line(),
        "",
        *hand_rule_table(),
        "",
        "The same views with other grasps (the network's grasps that pass the geometric tests, the 6-DoF network's), "
        "run before the centre mask and paired with that table: [history](../history/centre-mask-2026-12.md).",
        TILT_END,
    ])
    return block, report, chosen_page


def imagined_table(random_rows: list[dict[str, str]]) -> list[str]:
    """table1.md's lines on the ring's view chosen by imagined quality, paired with the random view."""
    from acevis.eval.metrics import wilson
    from acevis.train.arm_check import check_command, paired_tilts, read_arm_rows, tilt_rows

    chosen_rows = read_arm_rows(ARM_CHECK_IMAGINED / "arm_check.csv")
    rand = {t.ring: t for t in tilt_rows(random_rows)}
    chosen = {t.ring: t for t in tilt_rows(chosen_rows)}
    out = ["#### The view chosen by imagined grasp quality: ACE-NBV's step, on one ring", "",
           "The same instances and rings; the model's view is now the ring's azimuth (of 8, the random one among them) "
           "whose imagined best grasp quality on the initial view's TSDF is highest, as ACE-NBV scores its "
           "candidates, then the same fusion, grasp and execution. Paired with the random view (exact McNemar; "
           f"[its page]({ARM_CHECK_IMAGINED.relative_to(RESULTS)}/arm_check.md)). The checkpoint it names is the "
           "shipped network before calibration (gitignored; sha256 in docs/history/checkpoints.md); from a fresh "
           "clone leave `--checkpoint` out: the shipped, calibrated file gave the same outcome on every row "
           "(2026-12-24), only the quality column differs.", "",
           "```", check_command(ARM_CHECK_IMAGINED.relative_to(ROOT), ROOT), "```", "",
           f"![Per tilt: a grasp exists from the ring, from the model's view, and the arm's success with the model's "
           f"grasp, for the imagined view (solid) and the random view (dashed)]({ARM_CHECK_IMAGINED.relative_to(RESULTS)}"
           "/arm_check.png)", "",
           "| tilt (deg) | a grasp exists from the view: random / imagined | the arm lifts with the model's grasp: random / "
           "imagined | difference (only imagined / only random, p) | imagined - ring oracle (points) | imagined - its "
           "view's oracle (points) | target |",
           "|---:|---:|---:|---:|---:|---:|---|"]
    for t in paired_tilts(chosen_rows, random_rows):
        r, c = rand[t.ring], chosen[t.ring]
        target = SIDE_TARGETS.get(t.ring)
        verdict = "" if target is None else (f">= {pct(target)}: " + (
            "met" if c.model_arm / c.instances >= target else f"missed by {100 * (target - c.model_arm / c.instances):.0f} pts"))
        out.append(f"| {t.ring:g} | {pct(r.view_with / r.instances)} / {pct(c.view_with / c.instances)} | "
                   f"{pct(t.b_ok / t.n)} / **{pct(t.a_ok / t.n)}** | {100 * (t.a_ok - t.b_ok) / t.n:+.1f} "
                   f"({t.only_a} / {t.only_b}, p = {t.p:.2g}) | "
                   f"{100 * (c.model_arm / c.instances - wilson(c.with_grasp, c.instances).value):+.1f} | "
                   f"{100 * (c.model_arm - c.view_with) / c.instances:+.1f} | {verdict} |")
    steep = max(rand)
    r, c = rand[steep], chosen[steep]
    budget = {t.ring: t for t in tilt_rows(read_arm_rows(ARM_CHECK_BUDGET / "arm_check.csv"))}
    copies = json.loads((ARM_CHECK / "arm_check.json").read_text()).get("view_copies", 8)
    small = json.loads((ARM_CHECK_BUDGET / "arm_check.json").read_text()).get("view_copies", 8)
    rings = " / ".join(f"{g:g}" for g in rand)
    out += ["", f"From a random view of the {steep:g}-deg ring the floating hand finds a grasp in "
            f"{pct(r.view_with / r.instances)} of the instances, and the arm lifts the target with the model's grasp in "
            f"{pct(r.model_arm / r.instances)}. The model's gap to its own view's oracle is "
            f"{', '.join(f'{100 * (t.model_arm - t.view_with) / t.instances:+.0f}' for t in rand.values())} points at "
            f"{rings} deg. That oracle is a lower bound: with {small} tries of the view instead of {copies} "
            f"([{ARM_CHECK_BUDGET.name}/]({ARM_CHECK_BUDGET.name}/arm_check.md)) it finds a grasp from "
            f"{' / '.join(f'{100 * t.view_with / t.instances:.0f}' for t in budget.values())} % of the random views, "
            f"with {copies} {' / '.join(f'{100 * t.view_with / t.instances:.0f}' for t in rand.values())} %. Choosing the "
            f"view as ACE-NBV does takes the arm to {pct(c.model_arm / c.instances)} at {steep:g} deg: which side the robot "
            "looks from decides whether a side grasp exists.", "", replicate_line(), "", ring_choice_line(chosen_rows)]
    return out


def replicate_line() -> str:
    """The declared replicate: imagined against random view on new instances, at the two steep rings."""
    from acevis.train.arm_check import check_command, paired_tilts, read_arm_rows

    rand = read_arm_rows(ARM_CHECK_REPLICATE / "random" / "arm_check.csv")
    chosen = read_arm_rows(ARM_CHECK_REPLICATE / "imagined" / "arm_check.csv")
    seeds = sorted({int(r["seed"]) for r in rand})
    tilts = {t.ring: t for t in paired_tilts(chosen, rand)}
    steep = max(tilts)
    t = tilts[steep]
    held = t.a_ok > t.b_ok and t.p < 0.01
    parts = [f"at {ring:g} deg {pct(x.b_ok / x.n)} from the random view against {pct(x.a_ok / x.n)} from the imagined one "
             f"({100 * (x.a_ok - x.b_ok) / x.n:+.0f} points, {x.only_a} / {x.only_b}, p = {x.p:.2g})"
             for ring, x in sorted(tilts.items()) if ring >= 45.0]
    return (f"A replicate, declared in commit {REPLICATE_DECLARED} before it ran, on {len(seeds)} new instances (seeds "
            f"{seeds[0]}-{seeds[-1]}, the shipped file; `{check_command(ARM_CHECK_REPLICATE.relative_to(ROOT) / 'random', ROOT)}`, "
            f"then the same with `--view-choice imagined --oracle-from` that folder): " + "; ".join(parts)
            + f". Its bar (the imagined view ahead at {steep:g} deg, p < 0.01) is " + ("met." if held else "**not met**."))


def ring_choice_line(rows: list[dict[str, str]]) -> str:
    """Which ring to grasp from, per instance of the imagined-view check: the arm's success from the
    top-down view, from the ring whose grasp has the highest calibrated quality (the shipped network's
    calibration applied to the check's raw qualities: how ACE-NBV's stop rule compares views), and
    from the best ring in hindsight (an upper bound for any choice among these views)."""
    from collections import defaultdict

    import numpy as np

    from acevis.core.model.calibration import QualityCalibration
    from acevis.core.model.checkpoint import read_metadata

    shipped = read_metadata(WEIGHTS / "ace_nbv.pt")
    checked = json.loads((ARM_CHECK_IMAGINED / "arm_check.json").read_text()).get("checkpoint_sha256")
    if shipped["meta"].get("calibrated_from_sha256") != checked:
        raise SystemExit(f"render_table1: {ARM_CHECK_IMAGINED.name} ran another network than the shipped one was "
                         "calibrated from: its raw qualities cannot take the shipped calibration")
    graded = [r for r in rows if r["model_q"]]
    calibrated = QualityCalibration.from_dict(shipped["calibration"]).apply_numpy(
        np.array([float(r["model_q"]) for r in graded]), np.deg2rad([float(r["ring"]) for r in graded]))
    by: dict[str, dict[float, tuple[bool, float]]] = defaultdict(dict)
    for r, cq in zip(graded, calibrated, strict=True):
        by[r["seed"]][float(r["ring"])] = (r["model_arm"] == "1", float(cq))
    n = len({r["seed"] for r in rows})
    top = sum(v.get(0.0, (False, 0.0))[0] for v in by.values())
    best = [max(v.items(), key=lambda kv: kv[1][1]) for v in by.values()]
    chosen = sum(ok for _, (ok, _) in best)
    chose_top = sum(ring == 0.0 for ring, _ in best)
    hindsight = sum(any(ok for ok, _ in v.values()) for v in by.values())
    return (f"Which ring to grasp from (the same {n} instances, each ring's imagined view): the arm succeeds from the "
            f"top-down view in {pct(top / n)}, from the ring whose grasp has the highest calibrated quality in "
            f"{pct(chosen / n)} (top-down in {chose_top} of them), from the best ring in hindsight in {pct(hindsight / n)}. "
            "There is room above one top-down view, but the calibrated quality, which ACE-NBV's stop rule compares "
            "views by, nearly always prefers the top-down grasp and does not tell which top-down grasps will fail: "
            "why ACE-NBV's margin over top-view is small in Table 1 when every episode grasps.")


ARM_CHECK_PUSH = RESULTS / "arm_check_push"
"""The same check with the floating hand pushing through contacts on the way in, as the arm does."""


def hand_rule_table() -> list[str]:
    """The labels' rule against the arm: the datagen hand ('fail' on any approach contact) and a hand
    that pushes on as the arm does, on the same scenes (the push run's seeds)."""
    from acevis.train.arm_check import check_command, read_arm_rows, tilt_rows

    push_rows = read_arm_rows(ARM_CHECK_PUSH / "arm_check.csv")
    seeds = {r["seed"] for r in push_rows}
    fail_rows = [r for r in read_arm_rows(ARM_CHECK / "arm_check.csv") if r["seed"] in seeds]
    fail, push = tilt_rows(fail_rows), tilt_rows(push_rows)
    out = [f"#### The labels' rule against the arm ({len(seeds)} of the scenes, "
           f"`{check_command(ARM_CHECK_PUSH.relative_to(ROOT), ROOT)}`)", "",
           "The datagen labels fail a floating-hand trial on any contact during the approach (VGN's rule); the arm "
           "pushes on. With a hand that pushes on too, its verdict on the network's grasps matches the arm's, and "
           "the arm still lifts the extra grasps it labels successful: round 4 relabelled with it "
           "([round4-push](round4-push/README.md)).", "",
           "| tilt (deg) | centres labelled successful: fail / push | the network's grasps (each pair: the same grasps), hand (fail) / arm | "
           "hand (push) / arm | the arm lifts the push hand's successes |", "|---:|---:|---:|---:|---:|"]
    for f, p in zip(fail, push, strict=True):
        out.append(f"| {f.ring:g} | {pct(f.hand_ok / f.tried)} / {pct(p.hand_ok / p.tried)} | "
                   f"{pct(f.model_hand / f.instances)} / {pct(f.model_arm / f.instances)} | "
                   f"{pct(p.model_hand / p.instances)} / {pct(p.model_arm / p.instances)} | "
                   f"{pct(p.arm_ok / p.arm_n) if p.arm_n else '-'} |")
    return out


def confident_line() -> str:
    """How often the executed grasps of Table 1 with calibrated q >= 0.9 succeeded, per policy."""
    from acevis.eval.metrics import wilson

    rows = [r for r in read_rows(RUN / "episodes.csv") if r.get("executed_quality")]
    parts, below = [], []
    for pol in TABLE1_POLICIES:
        hi = [r for r in rows if r["policy"] == pol and float(r["executed_quality"]) >= 0.9]
        if hi:
            w = wilson(sum(r["outcome"] == "success" for r in hi), len(hi))
            parts.append(f"{pol} {pct(w.value)} of {len(hi)}")
            if w.value < 0.95:
                below.append(f"{pol} [{pct(w.lo)}, {pct(w.hi)}]")
    bar = "every policy" + (f" but {', '.join(below)}, with their 95 % intervals" if below else "")
    return ("Where the learned detector is confident its grasps are precise: of Table 1's executed grasps with "
            "calibrated q >= 0.9, " + ", ".join(parts) + f" succeeded (the bar of 95 %: {bar}). From a tilted "
            "view the network's best grasp is rarely that confident (its mean quality by tilt above).")


def wrap(text: str, max_lines: int) -> list[str]:
    """``text`` in at most ``max_lines`` lines, none of which Markdown would read as a list, heading,
    quote or table row (nor one that starts with the "= " of a broken "p = ...")."""
    for width in range(128, 100, -1):
        lines = textwrap.wrap(text, width=width, break_long_words=False, break_on_hyphens=False)
        if len(lines) <= max_lines and not any(BLOCK_START.match(line) or line.startswith("= ") for line in lines):
            return lines
    raise SystemExit(f"render_table1: the card's paragraph does not fit in {max_lines} lines")


def render(card_text: str) -> tuple[str, str, str]:
    """(README block, table1.md block, card block); the per-tilt blocks: :func:`tilt_section`."""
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


def details_block(sums: dict, order: list[str], n: int) -> str:
    """table1.md under the table: the run (wall time, machine), why episodes did not succeed, ace-nbv paired
    against each policy, and the same episodes at the paper's q_min 0.9; all from RUN's files."""
    from acevis.eval.comparisons import failure_table, paired_table
    from acevis.eval.thresholds import sweep_rates

    cfg = json.loads((RUN / "config.json").read_text())
    runs = cfg.get("runs", [])
    rows = read_rows(RUN / "episodes.csv")
    run_q = float(cfg.get("identity", {}).get("loop", {}).get("q_min", 0.0))
    execute = str(cfg.get("identity", {}).get("loop", {}).get("execute_grasp", "latest"))
    q9 = "; ".join(f"{p} {pct(sr.value)} (aborted {pct(ar.value)})" for p in ("ace-nbv", "top-view")
                   for _, sr, ar in sweep_rates([r for r in rows if r["policy"] == p], run_q, execute, [0.9]))
    start, end = markers("table1-details", "render_table1")
    return "\n".join([
        start,
        f"{len(order)} x {n} episodes in {run_minutes(cfg):.1f} minutes on {run_hardware('render_table1', [cfg])}, "
        f"{run_workers(cfg)} "
        f"({len(runs)} run{'s' if len(runs) != 1 else ''} of `acevis eval` into the folder).",
        "",
        "Why episodes did not succeed (episodes, share of N):",
        "",
        failure_table(rows, order).rstrip("\n"),
        "",
        "#### ace-nbv against each policy, paired on the shared scenes (exact McNemar)",
        "",
        paired_table(rows, "ace-nbv", order).rstrip("\n"),
        "",
        f"At the paper's q_min 0.9 (re-read from the same episodes): {q9} ([table1/compare.md](table1/compare.md)).",
        end,
    ])


def agreement_block(sums: dict, order: list[str]) -> str:
    """table1.md's "what agrees with the paper and what does not", every number from RUN and CONFIRM."""
    from acevis.eval.comparisons import paired_comparison

    rows = read_rows(RUN / "episodes.csv")
    cmp = {p: paired_comparison(rows, "ace-nbv", p) for p in order if p != "ace-nbv"}
    a, cf = sums["ace-nbv"], confirm_pooled()
    paper = {p: PAPER_TABLE1[p][0] for p in PAPER_TABLE1}

    def d(p: str) -> str:
        c = cmp[p]
        return f"{100 * c.sr_difference:+.1f} points ({c.reference_only} / {c.other_only}, p = {c.p_value:.2g})"

    weak = ("initial-view", "fixed-traj", "breyer-ig")
    lo = min(100 * cmp[p].sr_difference for p in weak)
    hi = max(100 * cmp[p].sr_difference for p in weak)
    pmax = max(cmp[p].p_value for p in weak)
    sr2 = a.sr2.value
    lines = [
        "#### What agrees with the paper and what does not",
        "",
        f"- **ACE-NBV against the paper's numbers**: {pct(a.sr.value)} in {a.views.value:.2f} views, 2-Views SR "
        f"{pct(sr2)} (the paper: {paper_pct(PAPER_TABLE1['ace-nbv'][0])}, {PAPER_TABLE1['ace-nbv'][3]:.2f}, "
        f"{paper_pct(PAPER_TABLE1['ace-nbv'][4])}); above initial-view, fixed-traj and Breyer's information gain by "
        f"{lo:.0f}-{hi:.0f} points (p <= {pmax:.0e}); against giga-nbv {d('giga-nbv')}; against one top-down view "
        f"{d('top-view')} here and {100 * cf['d']:+.1f} points [{100 * cf['lo']:+.1f}, {100 * cf['hi']:+.1f}] on "
        f"{cf['n']:,} fresh scenes declared beforehand (p = {cf['p']:.2g}; the paper: "
        f"{100 * (paper['ace-nbv'] - paper['top-view']):+.0f})." + paper_rule_text(),
        f"- **The ablations**: the full model against the one without C_geo and C_ray {d('ace-nbv-no-geo-ray')}, "
        f"against the one without view synthesis {d('ace-nbv-no-nvs')} (the paper: "
        f"{100 * (paper['ace-nbv'] - paper['ace-nbv-no-geo-ray']):+.0f} and {100 * (paper['ace-nbv'] - paper['ace-nbv-no-nvs']):+.0f})"
        + ("; the view-synthesis branch shows no benefit in the loop on our data." if cmp["ace-nbv-no-nvs"].p_value >= 0.05
           or cmp["ace-nbv-no-nvs"].sr_difference <= 0 else "."),
        f"- **Breyer's information gain is far below the paper's ({pct(sums['breyer-ig'].sr.value)} against "
        f"{paper_pct(paper['breyer-ig'])})**, initial-view and fixed-traj {pct(sums['initial-view'].sr.value)} and "
        f"{pct(sums['fixed-traj'].sr.value)} against {paper_pct(paper['initial-view'])} and "
        f"{paper_pct(paper['fixed-traj'])}: they end at tilted views, and under this preset they grasp with ACE's "
        "view-tied detector from there, where its grasps succeed least (the per-tilt section above). With their own "
        "6-DoF detector: [table1-paper.md](table1-paper.md).",
        f"- **Top-view is above the paper's** ({pct(sums['top-view'].sr.value)} against {paper_pct(paper['top-view'])}): "
        "the detector is at its best looking straight down, which is also why ACE-NBV gains little or nothing over it.",
        ace_6dof_text(rows),
    ]
    start, end = markers("table1-agreement", "render_table1")
    return "\n".join([start, *lines, end])


def side_block() -> str:
    """The README's sentences on side grasps, from the two arm checks (random and imagined view)."""
    from acevis.train.arm_check import read_arm_rows, tilt_rows

    rand = {t.ring: t for t in tilt_rows(read_arm_rows(ARM_CHECK / "arm_check.csv"))}
    chosen = {t.ring: t for t in tilt_rows(read_arm_rows(ARM_CHECK_IMAGINED / "arm_check.csv"))}
    steep, mid = max(rand), sorted(rand)[-2]
    r = rand[steep]
    start, end = markers("table1-side", "render_table1")
    return (f"{start}Why policies that end at tilted views lose in the shared-detector table: they grasp along the last "
            f"view, and a random view of a steep ring often has no grasp. At {steep:g} deg the floating hand finds one "
            f"from {pct(r.view_with / r.instances)} of random views and the arm lifts the target with the network's best "
            f"grasp from {pct(r.model_arm / r.instances)}; from the ring's view that the network imagines best, "
            f"{pct(chosen[steep].model_arm / chosen[steep].instances)} ({pct(chosen[mid].model_arm / chosen[mid].instances)} "
            f"at {mid:g} deg against {pct(rand[mid].model_arm / rand[mid].instances)}; `acevis scenes arm-check "
            f"--view-oracle --view-choice imagined`, [the per-tilt tables](docs/results/table1.md#side-grasps-by-approach-tilt)). "
            f"From a random view the network's best grasp is within "
            f"{max(100 * (t.view_with - t.model_arm) / t.instances for t in rand.values()):.0f} points of what that view "
            f"holds at every tilt.{end}")


def verdict_block() -> str:
    """The README's sentence on ACE-NBV against one top-down view, from the declared confirmatory run(s)."""
    cf = confirm_pooled()
    if cf["p"] < 0.05 and cf["d"] > 0:
        head = f"ACE-NBV is ahead of one top-down view by {100 * cf['d']:.1f} points"
    elif cf["p"] < 0.05:
        head = f"ACE-NBV is behind one top-down view by {-100 * cf['d']:.1f} points"
    else:
        head = f"ACE-NBV and one top-down view are level ({100 * cf['d']:+.1f} points"
    tail = (f" [{100 * cf['lo']:+.1f}, {100 * cf['hi']:+.1f}], p = {cf['p']:.2g}, on {cf['n']:,} fresh scenes declared "
            "beforehand" + (")" if cf["p"] >= 0.05 else ""))
    pr = paper_rule_confirm()
    if pr is not None:
        a = pr[0.9]
        tail += (f" (every grasp executed), and {100 * a['d']:+.1f} points [{100 * a['lo']:+.1f}, {100 * a['hi']:+.1f}] "
                 f"(p = {a['p']:.2g}, {a['n']:,} more) under the paper's rule of aborting below quality 0.9")
    start, end = markers("table1-verdict", "render_table1")
    return f"{start}{head}{tail}{end}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    texts = {p: p.read_text() for p in (README, PAGE, CARD)}
    if CARD_START not in texts[CARD] or CARD_END not in texts[CARD]:
        print(f"render_table1: {CARD} has no {CARD_START} ... {CARD_END} block", file=sys.stderr)
        return 2
    readme, page, card = render(texts[CARD])
    tilt_block, tilt_page, chosen_page = tilt_section()
    sums, order, n = shared_table()
    wanted = []
    extra = ((PAGE, (*markers("table1-details", "render_table1"), details_block(sums, order, n))),
             (PAGE, (*markers("table1-agreement", "render_table1"), agreement_block(sums, order))),
             (README, (*markers("table1-verdict", "render_table1"), verdict_block())),
             (README, (*markers("table1-side", "render_table1"), side_block())))
    for path, (start, end, block) in ((README, (START, END, readme)), (PAGE, (START, END, page)), *extra,
                                      (PAGE, (TILT_START, TILT_END, tilt_block)),
                                      (CARD, (CARD_START, CARD_END, card)),
                                      *((CARD, (*markers(k, "render_table1"), v.join(markers(k, "render_table1"))))
                                        for k, v in card_inline().items())):
        new = with_block(texts[path], start, end, block)
        if new is None:
            print(f"render_table1: {path} has no {start} ... {end} block", file=sys.stderr)
            return 2
        texts[path] = new
        wanted.append((path, new))
    from acevis.train.arm_check import arm_check_page

    wanted = list({p: t for p, t in wanted}.items()) + [(ARM_CHECK / "arm_check.md", tilt_page),
                                                         (ARM_CHECK_IMAGINED / "arm_check.md", chosen_page)] + [
        (ARM_CHECK_REPLICATE / leg / "arm_check.md", arm_check_page((ARM_CHECK_REPLICATE / leg).relative_to(ROOT), ROOT))
        for leg in ("random", "imagined")]
    if not args.check:  # the picture beside the imagined-view page (PNG bytes vary with matplotlib: not checked)
        from acevis.train.arm_check import write_arm_check_plot

        write_arm_check_plot(ARM_CHECK_IMAGINED.relative_to(ROOT), ROOT)
    return write_or_check("render_table1", wanted, args.check)


if __name__ == "__main__":
    raise SystemExit(main())
