"""Render docs/results/table2.md and the README's Table-2 block from the files they come from.

    .venv/bin/python scripts/render_table2.py [--check]

Reads docs/results/table2/ (an `acevis eval --preset table2` folder: episodes.csv, config.json,
table.md, plots; plus oracle.csv from `acevis scenes check`) and docs/results/table2-learned/ (the
same scenes with the learned detector). Every number on the page comes from those files; nothing is
typed by hand. --check: exit 1 when the committed page or README block differ from a fresh render.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import checkpoints_used, page_and_readme_main, pct  # noqa: E402

from acevis.eval.comparisons import failure_table, paired_comparison  # noqa: E402
from acevis.eval.families import family_table, paper_totals, paper_trials_table, time_table  # noqa: E402
from acevis.eval.metrics import summarize  # noqa: E402
from acevis.eval.report import markdown_table  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402
from acevis.presets import TABLE1_POLICIES  # noqa: E402
from acevis.train.oracle_run import oracle_report, read_oracle_rows  # noqa: E402

RESULTS = ROOT / "docs" / "results"
FOLDER = RESULTS / "table2"
LEARNED = RESULTS / "table2-learned"
RINGS75 = RESULTS / "table2-rings75"
PAGE = RESULTS / "table2.md"
README = ROOT / "README.md"
START, END = "<!-- table2:start (scripts/render_table2.py) -->", "<!-- table2:end -->"


def sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()[:12]



def render() -> tuple[str, str]:
    rows = read_rows(FOLDER / "episodes.csv")
    cfg = json.loads((FOLDER / "config.json").read_text())
    order = [p for p in TABLE1_POLICIES if p in {r["policy"] for r in rows}]
    sums = {s.policy: s for s in summarize(rows, int(cfg.get("t_max", 8)), order)}
    seeds = sorted({int(r["seed"]) for r in rows})
    ace, top, brey, fixed = (sums.get(p) for p in ("ace-nbv", "top-view", "breyer-ig", "fixed-traj"))
    cmp_b = paired_comparison(rows, "ace-nbv", "breyer-ig")
    cmp_f = paired_comparison(rows, "ace-nbv", "fixed-traj")
    cmp_t = paired_comparison(rows, "ace-nbv", "top-view")

    def better(c: object) -> bool:
        return c.reference_only > c.other_only and c.p_value < 0.05  # type: ignore[attr-defined]

    targets = [
        ("ACE-NBV SR over the families >= 80 %", pct(ace.sr.value) + f" [{pct(ace.sr.lo)}, {pct(ace.sr.hi)}]",
         ace.sr.value >= 0.80),
        ("ACE-NBV views <= 3.5", f"{ace.views.value:.2f}", ace.views.value <= 3.5),
        ("top-view SR <= 35 %", pct(top.sr.value), top.sr.value <= 0.35),
        ("ACE-NBV above Breyer's, paired p < 0.05",
         f"{100 * cmp_b.sr_difference:+.1f} pp, {cmp_b.reference_only} vs {cmp_b.other_only} scenes, p = {cmp_b.p_value:.3g}",
         better(cmp_b)),
        ("ACE-NBV above fixed-traj, paired p < 0.05",
         f"{100 * cmp_f.sr_difference:+.1f} pp, {cmp_f.reference_only} vs {cmp_f.other_only} scenes, p = {cmp_f.p_value:.3g}",
         better(cmp_f)),
        ("ACE-NBV fewer views than Breyer's", f"{ace.views.value:.2f} vs {brey.views.value:.2f}",
         ace.views.value < brey.views.value),
    ]
    oracle_rows = read_oracle_rows(FOLDER / "oracle.csv")
    oracle_md = oracle_report(oracle_rows) if oracle_rows else ""
    learned = read_rows(LEARNED / "episodes.csv") if (LEARNED / "episodes.csv").exists() else []
    r75 = read_rows(RINGS75 / "episodes.csv") if (RINGS75 / "episodes.csv").exists() else []
    r75_section = rings75_section(rows, r75)
    lsums = summarize(learned, 8) if learned else []
    lreasons: dict[str, int] = {}
    for r in learned:
        lreasons[r.get("exec_reason") or r["outcome"]] = lreasons.get(r.get("exec_reason") or r["outcome"], 0) + 1
    paper_ace = paper_totals("ace-nbv")
    assert paper_ace is not None
    why = ace_breakdown(rows)
    cmd_eval = "acevis eval --preset table2 --episodes 300 --workers 2 --out runs/table2"
    page = f"""# Table 2 in simulation: hard scenes where the choice of view decides the grasp

The paper's real-robot Table 2 puts each method in five arranged scenes "with heavy occlusion and
targets whose shape allows only some grasp directions", 5 trials each. acevis builds five such
scene families in SAPIEN (`acevis scenes`, [acevis/sim/hard_scenes.py](../../acevis/sim/hard_scenes.py)):
**shelf**, **overhang**, **cubby** (a board, slab or roof 6.5-8 cm over the target), and
**tall-neighbours**, **corner** (a box longer than the open hand between 18-22 cm neighbours or
walls). Each instance perturbs object sizes, poses and gaps and the arm's initial view. Here:
**{len(seeds)} instances** (seeds {seeds[0]}..{seeds[-1]}, family = seed % 5, so
{len(seeds) // 5} per family), {len(order)} policies, paired on the same instances. No hard-scene
instance was used to train or calibrate anything: the shipped models saw packed clutter only
(training seeds 100000..100599 and 200000..201899, calibration 500000..500299).

![the five families, initial view and front left](table2/families.png)

```
{cmd_eval}      # this table (resumable)
acevis scenes check --episodes 300 --workers 2 --out runs/oracle   # the oracle column below
acevis eval --preset table2 --policy-arg detector=model --policies ace-nbv,top-view,breyer-ig \\
    --episodes {len({r['seed'] for r in learned}) or 50} --workers 2 --out runs/table2-learned   # the learned detector on the same scenes
.venv/bin/python scripts/render_table2.py                      # this page and the README block
make demo SCENE=hard:tall-neighbours                          # one hard episode, then acevis view out/demo
```

`--preset table2`: every policy grasps with the model-free 6-DoF antipodal detector on its fused
TSDF (`detector=geometric`; with the learned detector every policy fails here, below) and executes
only grasps the arm can reach (`reachable_only`: inverse kinematics of pre-grasp, approach and lift,
Breyer et al.'s filter), 5 cm lift (the boards leave 6.5-8 cm), table1's stop rule (q 0.9, no
imagined gain, 8 views) and candidate rings 0-60 deg. So the table compares the *views* each
policy chooses, with the same grasps. Files: [table2/](table2/) (episodes.csv sha256
{sha(FOLDER / 'episodes.csv')}, table.md, table.csv, plots, oracle.csv). Checkpoints of the run:
{checkpoints_used(rows)}.

## Result ({len(rows)} episodes)

{markdown_table(list(sums.values()))}
SR/FR/AR: success, failure (a grasp executed and lost), abort (no reachable grasp found after the
views). Wilson 95 % intervals in brackets.

## The issue's targets, measured

| target | measured | met |
|---|---|---|
""" + "".join(f"| {t} | {m} | {'yes' if ok else '**no**'} |\n" for t, m, ok in targets) + f"""
## By scene family

{family_table(rows, "hard", order)}
## The paper's protocol (first 5 instances of each family) beside the paper

{paper_trials_table(rows, "hard", 5, order)}
The paper's SR is its real robot's (5 scenes x 5 trials; its GIGA is our giga-nbv). Our Time is the
simulated robot's clock (arm motion between views at 0.25 m/s + 0.1 s per picture, the grasp's
simulated execution) plus the measured planning on this CPU; the paper's is wall time of a real
arm, so only the order between methods compares.

## Time per episode ({len(rows)} episodes)

{time_table(rows, order)}
## ACE-NBV against each policy, paired on the same instances (exact McNemar)

| ace-nbv vs | shared | only ace-nbv | only other | SR difference | p |
|---|---:|---:|---:|---:|---:|
""" + "".join(
        f"| {p} | {c.n} | {c.reference_only} | {c.other_only} | {100 * c.sr_difference:+.1f} pp | {c.p_value:.3g} |\n"
        for p in order if p != "ace-nbv" for c in [paired_comparison(rows, "ace-nbv", p)]) + f"""
## Why episodes did not succeed

{failure_table(rows, order)}
## The physics oracle: is each family what it claims?

{oracle_md.split(chr(10), 1)[1].strip() if oracle_md else "(not run)"}

{oracle_verdict(oracle_rows, len(seeds))} The oracle is a floating hand: the arm adds its own
reach and link collisions, so it bounds what any policy can reach from above, not from below.

## With the learned detector (the shipped ACE network's grasps)

""" + (markdown_table(lsums) + f"""
On the first {len({r['seed'] for r in learned})} instances, with the learned detector for grasps
(`--policy-arg detector=model`), {sum(r['outcome'] == 'success' for r in learned)} of {len(learned)}
episodes succeed; executed grasps: {', '.join(f'{k} {v}' for k, v in sorted(lreasons.items(), key=lambda kv: -kv[1]))}.
The network was trained on packed clutter only: it has never seen a board, wall or roof, and its
grasps approach along the camera's axis, into the fixtures. Training on generated instances of
these families (issue 28 allows it) is what would change this; not done yet.
""" if learned else "(not run)\n") + f"""
{r75_section}
## Reading it

Choosing the view matters here as it does not in Table 1: one top-down view solves
{pct(top.sr.value)} (paper {paper_totals('top-view')[0]}/25), the initial view alone
{pct(sums['initial-view'].sr.value)}, ACE-NBV {pct(ace.sr.value)} in {ace.views.value:.2f} views
(paper {paper_ace[0]}/25 in {paper_ace[3]:.1f} views); ACE-NBV against top-view
{100 * cmp_t.sr_difference:+.1f} pp (p = {cmp_t.p_value:.2g}), against Breyer's
{100 * cmp_b.sr_difference:+.1f} pp (p = {cmp_b.p_value:.2g}). The targets it misses, and what the
episodes say about why:

- **SR {pct(ace.sr.value)} against 80 %.** {why['aborted']} of ACE-NBV's {why['n']} episodes end without a
  grasp the arm can reach after its views (aborted; {why['max_views']} of all its episodes used all
  {int(cfg.get('t_max', 8))} views), {why['failed']} execute one that fails ({why['collision']} of them collide
  at the pre-grasp: the model-free detector checks the hand against the fused TSDF, not the arm's
  links). By family it ranges from {why['worst']} to {why['best']}: where the grasps exist only
  from 60-75 deg under a board or beside a wall, the executable ones are rare (the oracle's counts by
  ring, above: a few per hundred centres at 75 deg, fewer at 60) and the detector seldom proposes one.
- **{ace.views.value:.2f} views against 3.5, and more than Breyer's {brey.views.value:.2f}.** The stop rule
  (q 0.9, or no candidate imagined better than the current grasp) rarely fires when no reachable grasp
  exists, so ACE-NBV looks until its budget; Breyer's stops when its information gain runs out.
- {rings75_verdict(rows, r75)}, and the learned detector is no way out: it
  never saw a fixture. What would: training ACE on generated instances of these families (its
  imagination was trained on packed clutter), and a detector whose collision check includes the arm.
"""
    ace_line = (f"| ACE-NBV | {pct(ace.sr.value)} [{pct(ace.sr.lo)}, {pct(ace.sr.hi)}] | {ace.views.value:.2f} | "
                f"{paper_ace[0]}/25, {paper_ace[3]:.1f} views |")
    block = "\n".join([
        START,
        f"**Table 2 in simulation** ({len(seeds)} hard instances, five families, the shared 6-DoF detector; "
        "[docs/results/table2.md](docs/results/table2.md)):",
        "",
        "| policy | SR [95 % CI] | views | paper (real robot) |",
        "|---|---:|---:|---:|",
        ace_line,
        *(f"| {p} | {pct(sums[p].sr.value)} [{pct(sums[p].sr.lo)}, {pct(sums[p].sr.hi)}] | {sums[p].views.value:.2f} | "
          + (f"{paper_totals(p)[0]}/25, {paper_totals(p)[3]:.1f} views |" if paper_totals(p) else "- |")  # type: ignore[index]
          for p in ("giga-nbv", "breyer-ig", "fixed-traj", "top-view", "initial-view") if p in sums),
        "",
        f"ACE-NBV vs Breyer's {100 * cmp_b.sr_difference:+.1f} pp (p = {cmp_b.p_value:.2g}), vs top-view "
        f"{100 * cmp_t.sr_difference:+.1f} pp (p = {cmp_t.p_value:.2g}), paired. Below the paper's bar "
        "(ACE-NBV >= 80 % in <= 3.5 views): missed, by how much and why on the page.",
        END,
    ])
    return page, block


def ace_breakdown(rows: list[dict[str, str]]) -> dict[str, object]:
    """ACE-NBV's episodes by how they ended, and its worst and best family (for "Reading it")."""
    from acevis.eval.families import rows_by_family

    mine = [r for r in rows if r["policy"] == "ace-nbv" and r.get("outcome") != "error"]
    fams = rows_by_family(mine, "hard")
    rate = {f: sum(r["outcome"] == "success" for r in v) / len(v) for f, v in fams.items()}
    worst, best = min(rate, key=lambda f: rate[f]), max(rate, key=lambda f: rate[f])
    return {"n": len(mine), "aborted": sum(r["outcome"] == "aborted" for r in mine),
            "failed": sum(r["outcome"] == "failure" for r in mine),
            "collision": sum(r.get("exec_reason") == "collision_pregrasp" for r in mine),
            "max_views": sum(r.get("stop_reason") == "max_views" for r in mine),
            "worst": f"{pct(rate[worst])} ({worst})", "best": f"{pct(rate[best])} ({best})"}


def rings75_section(rows: list[dict[str, str]], r75: list[dict[str, str]]) -> str:
    """The follow-up: the same instances with candidate rings down to 75 deg (the oracle's grasps sit
    at 60-75 deg), against the table's own episodes of the same policies and seeds."""
    if not r75:
        return ""
    seeds = {r["seed"] for r in r75}
    lines = ["## Follow-up: candidate views down to 75 deg\n",
             f"The oracle's successful grasps sit at 60-75 deg, the table's candidate rings stop at 60. The same "
             f"{len(seeds)} instances (the lowest seeds) with rings 0/15/30/45/60/75 deg "
             "(`--policy-arg polar_deg=0,15,30,45,60,75`, files in [table2-rings75/](table2-rings75/)):\n",
             "| policy | SR, rings to 60 (the table) | SR, rings to 75 | views (60 / 75) | paired: only 75 / only 60, p |",
             "|---|---:|---:|---:|---:|"]
    for p, c in rings75_pairs(rows, r75).items():
        lines.append(f"| {p} | {pct(c['sr60'])} | {pct(c['sr75'])} | {c['v60']:.2f} / {c['v75']:.2f} | "
                     f"{c['only75']} / {c['only60']}, p = {c['p']:.2g} |")
    return "\n".join(lines) + "\n"


def rings75_pairs(rows: list[dict[str, str]], r75: list[dict[str, str]]) -> dict[str, dict]:
    """Per policy of the follow-up: SR and views with rings to 60 (the table's episodes of the same
    seeds) and to 75 deg, the paired counts and the exact McNemar p."""
    from acevis.eval.comparisons import mcnemar_exact

    seeds = {r["seed"] for r in r75}
    out = {}
    for p in [p for p in TABLE1_POLICIES if p in {r["policy"] for r in r75}]:
        a = [r for r in rows if r["policy"] == p and r["seed"] in seeds and r.get("outcome") != "error"]
        b = [r for r in r75 if r["policy"] == p and r.get("outcome") != "error"]
        sa = {r["seed"]: r["outcome"] == "success" for r in a}
        sb = {r["seed"]: r["outcome"] == "success" for r in b}
        shared = sorted(set(sa) & set(sb))
        only_b = sum(1 for s in shared if sb[s] and not sa[s])
        only_a = sum(1 for s in shared if sa[s] and not sb[s])
        out[p] = {"sr60": sum(sa.values()) / max(len(sa), 1), "sr75": sum(sb.values()) / max(len(sb), 1),
                  "v60": sum(int(r["n_views"]) for r in a) / max(len(a), 1),
                  "v75": sum(int(r["n_views"]) for r in b) / max(len(b), 1),
                  "only75": only_b, "only60": only_a, "p": mcnemar_exact(only_b, only_a)}
    return out


def rings75_verdict(rows: list[dict[str, str]], r75: list[dict[str, str]]) -> str:
    """The reading's phrase on the follow-up, from its paired tests."""
    pairs = rings75_pairs(rows, r75)
    if not pairs:
        return "**Views to 75 deg were not tried**"
    helped = [p for p, c in pairs.items() if c["p"] < 0.05 and c["only75"] > c["only60"]]
    detail = ", ".join(f"{p} {100 * (c['sr75'] - c['sr60']):+.0f} points, p = {c['p']:.2g}" for p, c in pairs.items())
    if helped:
        return f"**Views to 75 deg help {', '.join(helped)}** ({detail}; the follow-up above)"
    return f"**Views to 75 deg make no significant difference** ({detail}; the follow-up above)"


def oracle_verdict(rows: list[dict[str, str]], n_table: int) -> str:
    """One sentence on the oracle run: how many of the table's instances it checked, and which
    families pass both bars."""
    from acevis.sim.hard_scenes import FAMILIES
    from acevis.train.oracle_run import family_checks

    if not rows:
        return "The oracle has not been run on these instances."
    checks = {c.family: c for c in family_checks(rows)}
    fails = [f"{f} (not checked)" if f not in checks else
             f"{f} (any {100 * checks[f].any / checks[f].n:.0f} %, top-down {100 * checks[f].top_down / checks[f].n:.0f} %)"
             for f in FAMILIES if f not in checks or not checks[f].passes]
    head = (f"The oracle checked {len(rows)} of the table's {n_table} instances (the lowest seeds: every family "
            f"alike); {sum(int(r['any']) for r in rows)} have a grasp of the target, "
            f"{sum(int(r['top_down']) for r in rows)} one from above.")
    if not fails:
        return head + " Every family passes both bars: each is hard for the reason it claims."
    return head + " Families that miss a bar: " + ", ".join(fails) + "."


def main() -> int:
    return page_and_readme_main("render_table2", __doc__, render, PAGE, README, START, END)


if __name__ == "__main__":
    raise SystemExit(main())
