"""Each policy of one evaluation folder against itself in another, paired on their shared seeds:
what a code or checkpoint change did to every row of a table (markdown on stdout).

    .venv/bin/python scripts/before_after.py BEFORE_DIR AFTER_DIR [--title T]

Per policy: SR before and after on the seeds both folders ran with the same scene (the
``scene_hash`` column), the scenes only one of them solved and the exact McNemar p; then the
sha256 of both ``episodes.csv`` files, so a page that quotes the table names its data even after
the files leave the tree.
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from acevis.eval.comparisons import paired_comparison  # noqa: E402
from acevis.eval.store import read_rows  # noqa: E402


def before_after(before: Path, after: Path) -> str:
    """The markdown table (see module docstring)."""
    old, new = read_rows(before / "episodes.csv"), read_rows(after / "episodes.csv")
    scene = {(r["policy"], r["seed"]): r.get("scene_hash", "") for r in old}
    policies = list(dict.fromkeys(r["policy"] for r in new if (r["policy"], r["seed"]) in scene))
    lines = ["| policy | scenes | SR before | SR after | difference | only after / only before | exact McNemar p |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for p in policies:
        same = {r["seed"] for r in new if r["policy"] == p and scene.get((p, r["seed"])) == r.get("scene_hash", "")}
        rows = [dict(r, policy="before") for r in old if r["policy"] == p and r["seed"] in same] + \
               [dict(r, policy="after") for r in new if r["policy"] == p and r["seed"] in same]
        c = paired_comparison(rows, "after", "before")
        if not c.n:
            continue
        sr_a, sr_b = (c.both + c.reference_only) / c.n, (c.both + c.other_only) / c.n
        lines.append(f"| {p} | {c.n} | {100 * sr_b:.1f} % | {100 * sr_a:.1f} % | {100 * c.sr_difference:+.1f} pts "
                     f"| {c.reference_only} / {c.other_only} | {c.p_value:.2g} |")
    sha = {d: hashlib.sha256((d / "episodes.csv").read_bytes()).hexdigest()[:12] for d in (before, after)}
    lines += ["", f"Before: `{before}` (episodes.csv sha256 `{sha[before]}`); after: `{after}` (`{sha[after]}`)."]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("before", type=Path)
    ap.add_argument("after", type=Path)
    args = ap.parse_args(argv)
    for d in (args.before, args.after):
        if not (d / "episodes.csv").is_file():
            print(f"before_after: {d}: no episodes.csv (an `acevis eval --out` folder?)", file=sys.stderr)
            return 2
    print(before_after(args.before, args.after), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
