"""Compare evaluation runs on their shared seeds, and re-read them at higher q_min thresholds.

Each DIR is an `acevis eval` output folder (episodes.csv + config.json). Every (DIR, policy) is a
run; the first one (or --reference) is compared with each other run *paired*, on the seeds both
ran with the same scene (exact McNemar test), so two settings of one policy (another checkpoint,
--q-max, a policy argument) are compared as sharply as two policies of one folder. Seeds whose
scene differs between two runs (another --seed-base or scene generator) are left out of that
pair, with a warning. DIR+DIR pools folders into one run per policy: replicates of one setting on
other seeds (`--seed-base`), so a paired test covers all of their scenes.

--q-min Q1,Q2,... shows each run as if it had used these thresholds, without re-running: q_min only
decides whether the chosen grasp is executed or the episode aborted, so a run made with
--q-min 0 answers every threshold exactly (see acevis/eval/thresholds.py). Values below a run's
own q_min are shown as '-'. --abort-rate AR shows each run at its own q_min where it aborts the share
AR of its episodes: two detectors' quality scales compared at equal selectivity.

Prints markdown (a sweep table, then per threshold the Table-1 numbers, the failure breakdown and
the paired tests); --out FILE writes it too; --plot FILE.png draws SR and AR against q_min.

examples:
  acevis compare out/eval                                 the policies of one folder, first as reference
  acevis compare runs/top runs/ace --q-min 0,0.7,0.8,0.9  two folders at four thresholds
  acevis compare runs/top runs/ace --plot sweep.png       SR and AR against q_min, one line per run
  acevis compare runs/a runs/b --reference b/ace-nbv --out compare.md
  acevis compare runs/t1+runs/t1_rep --reference ace-nbv    two seed ranges pooled (800 scenes)
  acevis compare runs/paper --abort-rate 0.15              each run where it aborts 15 % (equal selectivity)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import float_in

    p.add_argument("dirs", nargs="+", metavar="DIR",
                   help="acevis eval output folders; A+B pools folders of different seeds into one run")
    p.add_argument("--policies", default=None, metavar="A,B,...", help="only these policies of each folder")
    p.add_argument("--q-min", default=None, metavar="Q1,Q2,...",
                   help="thresholds to re-read the runs at (default: each run's own q_min)")
    p.add_argument("--abort-rate", default=None, type=float_in(0.0, 1.0), metavar="AR",
                   help="also show each run at the q_min (0.01 steps) where it aborts this share of its episodes, "
                        "e.g. 0.15: detectors with different quality scales compared at equal selectivity")
    p.add_argument("--reference", default=None, metavar="LABEL",
                   help="the run the others are paired with (a label as printed; default the first run)")
    p.add_argument("--out", default=None, metavar="FILE", help="also write the markdown here")
    p.add_argument("--plot", default=None, metavar="FILE.png",
                   help="draw SR and AR of every run against q_min (from each run's own q_min to 0.98)")


def _q_list(text: str) -> list[float]:
    try:
        qs = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--q-min: expected comma-separated numbers in [0, 1], got {text!r}") from None
    bad = [q for q in qs if not 0.0 <= q <= 1.0]
    if not qs or bad:
        raise ValueError(f"--q-min: expected comma-separated numbers in [0, 1], got {text!r}")
    return qs


PLOT_SUFFIXES = (".png", ".pdf", ".svg")
"""File types ``--plot`` writes (matplotlib's savefig by suffix)."""


def main(args: argparse.Namespace) -> int:
    from acevis.config import prepare_out_file
    from acevis.eval.runs import RunError, load_runs, parse_pool, pool_warnings
    from acevis.eval.thresholds import plot_sweep, sweep_table

    if args.out:
        prepare_out_file(args.out)
    if args.plot:
        prepare_out_file(args.plot, "--plot", PLOT_SUFFIXES)
    try:
        wanted = [s.strip() for s in args.policies.split(",") if s.strip()] if args.policies else None
        runs = load_runs([parse_pool(d) for d in args.dirs], wanted)
        q_mins = _q_list(args.q_min) if args.q_min else sorted({r.q_min for r in runs})
        ref = args.reference or runs[0].label
        labels = [r.label for r in runs]
        if ref not in labels:
            raise RunError(f"--reference {ref!r} is not one of the runs: {', '.join(labels)}")
    except (RunError, ValueError) as e:
        print(f"acevis compare: error: {e}", file=sys.stderr)
        return 2
    for w in pool_warnings(runs) + _scene_warnings(runs, ref):
        print(f"acevis compare: warning: {w}", file=sys.stderr)
    md = [f"# Comparison of {len(runs)} run(s), paired with {ref}\n",
          "SR (AR) if each run had used q_min (`-`: below the run's own q_min, unknown)\n",
          sweep_table([(r.label, r.rows, r.q_min, r.execute_grasp) for r in runs], q_mins)]
    for q in q_mins:
        md.append(_section(runs, ref, q))
    if args.abort_rate is not None:
        md.append(_abort_rate_section(runs, ref, args.abort_rate))
    text = "\n".join(md)
    print(text)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(text)
    if args.plot:
        Path(args.plot).parent.mkdir(parents=True, exist_ok=True)
        plot_sweep([(r.label, r.rows, r.q_min, r.execute_grasp) for r in runs], args.plot)
        print(f"\nacevis compare: SR/AR against q_min in {args.plot}")
    return 0


def _scene_warnings(runs: list[Any], ref: str) -> list[str]:
    from acevis.eval.runs import scene_mismatches

    by = {r.label: r for r in runs}
    out = []
    ref_ck = by[ref].checkpoints
    for r in runs:
        if r.label == ref:
            continue
        bad = scene_mismatches(by[ref], r)
        if bad:
            out.append(f"{r.label} and {ref} have different scenes on {len(bad)} shared seed(s) "
                       f"(e.g. {bad[0]}): those seeds are left out of their paired test")
        if ref_ck and r.checkpoints and r.checkpoints != ref_ck:
            out.append(f"{r.label} and {ref} used different checkpoints ({', '.join(h[:10] for h in sorted(r.checkpoints))} "
                       f"vs {', '.join(h[:10] for h in sorted(ref_ck))}): the same q_min may not mean the same "
                       "success probability in both")
    return out


def _abort_rate_section(runs: list[Any], ref: str, abort_rate: float) -> str:
    """Each run re-read at its own q_min where it aborts ``abort_rate`` of its episodes (nearest on the grid)."""
    from acevis.eval.thresholds import q_min_at_abort_rate

    q_by = {r.label: q_min_at_abort_rate([r.rows], r.q_min, abort_rate, r.execute_grasp) for r in runs}
    head = (f"## Each run at the q_min where it aborts {100 * abort_rate:g} % of its episodes\n\n"
            + "; ".join(f"{label}: q_min {q:.2f} (aborts {100 * ar:.1f} %)" for label, (q, ar) in q_by.items())
            + "\n\n")
    return head + _section(runs, ref, 0.0, {label: q for label, (q, _) in q_by.items()}, title=False)


def _section(runs: list[Any], ref: str, q: float, q_by: dict[str, float] | None = None, title: bool = True) -> str:
    """The Table-1 numbers, k-views SR, failures and paired tests of every run at ``q`` (or at its own
    ``q_by[label]``)."""
    from acevis.eval.comparisons import failure_table, paired_table
    from acevis.eval.metrics import Interval, summarize
    from acevis.eval.report import k_views_table, markdown_table
    from acevis.eval.runs import paired_rows
    from acevis.eval.thresholds import rethreshold

    rows: list[dict[str, Any]] = []
    summaries = []
    inexact = []
    for r in runs:
        qr = q_by[r.label] if q_by is not None else q
        if qr < r.q_min - 1e-12:
            continue
        new, exact = rethreshold(r.rows, qr, r.q_min, r.execute_grasp)
        labelled = [dict(x, policy=r.label) for x in new]
        s = summarize(labelled, r.t_max, [r.label], [r.label] if r.single_view else [])[0]
        if not exact:
            from dataclasses import replace

            s = replace(s, sr2=Interval.na(), k_views_sr=[Interval.na()] * len(s.k_views_sr))
            inexact.append(r.label)
        summaries.append(s)
        rows += labelled
    names = [s.policy for s in summaries]
    out = ([f"## q_min = {q:g}\n"] if title else []) + [markdown_table(summaries), "\n### k-views SR\n",
                                                       k_views_table(summaries)]
    if inexact:
        out.append(f"\nk-views SR N/A for {', '.join(inexact)}: their budget grasps' qualities were not "
                   "recorded (best-seen runs from before the budget_quality column).\n")
    out += ["\n### Why episodes did not succeed\n", failure_table(rows, names)]
    paired = paired_table(paired_rows(runs, rows, ref), ref, names) if ref in names else ""
    if paired:
        out += [f"\n### {ref} against each run, paired on shared seeds and scenes (exact McNemar)\n", paired]
    return "\n".join(out)
