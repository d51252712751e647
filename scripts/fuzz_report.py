"""Run the hostile-input cases of tests/fuzz_cases.py (the ones tests/test_fuzz_inputs.py asserts,
at full size), kill runs and evaluations, and write the counts to docs/results/reliability.md.

usage: .venv/bin/python scripts/fuzz_report.py [--out docs/results/reliability.md] [--no-kill]

Exit status 1 when any case ended in an unclear error, a traceback, a silent wrong load, pickled
code that ran, or a worker that outlived its killed parent.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

import fuzz_cases as F  # noqa: E402 - needs tests/ on the path

COLUMNS = [("error", "clear errors"), ("partial", "flagged partial loads"), ("intact", "intact (damage not read)"),
           ("unclear", "unclear errors"), ("traceback", "tracebacks"), ("silent", "silent wrong"),
           ("code_exec", "code executed")]
WHAT = {
    "mcap": "the sample episode (recordings/sim-episode/episode.mcap) cut at 4 fixed and 8 seeded offsets and "
            "with 25 seeded one-bit flips, read by acevis.record.open",
    "recover": "the same variants through acevis recover (the copy must read back complete and hold exactly a "
               "prefix of the steps)",
    "bag": "a 5-frame ROS 2 bag (uncompressed and zstd chunks) cut short and bit-flipped, opened as a BagSource "
           "strictly and with allow_truncated (frames and poses compared with what was written)",
    "topics": "wrong depth/info/tf topics, a depth topic holding CameraInfo, camera/base frames missing from /tf, "
              "an episode opened as a bag, a bag opened as an episode, an empty folder",
    "checkpoint": "truncated, random, bit-flipped, wrongly structured (format, version, fields, config values, "
                  "altered weights, shapes, calibration) and code-carrying pickles (marker file payload), each "
                  "through load_checkpoint, read_metadata, load_model and the viewer's scorer",
    "cli": "bad values for run, eval, view, export-bag, recover, policies, bench (in-process acevis.cli.main): "
           "a non-zero exit and a last stderr line that names the value",
    "options": "every option a config class puts on a command line (every command; every policy's on acevis run), "
               "generated from the parsers with its type's bad values (nan, inf, 1e30, empty, text, two numbers, bad "
               "choices): refused by argparse or the config class, naming the field; and every number option a command adds "
               "itself (--workers, --episodes, --seed, --port, --tf-tolerance, ...) with nan, inf, +-1e30, -1, empty, "
               "text: refused by its own type saying what it expects (tests/test_fuzz_options.py)",
    "summary": "16 seeded one-bit flips inside the sample episode's MCAP summary section (schemas, indexes, "
               "statistics): read (must say corrupt, all steps from the data section) and recovered whole",
    "summary-recover": "the same variants through acevis recover (a complete copy with every step)",
    "rrd": "the sample episode logged by today's sink (per-step digests), 20 seeded one-bit flips, read_rrd: a "
           "clear error, damaged steps named and left out, or nothing covered hit; a verified step must equal the original",
    "episodes-csv": "the published Table-2 episodes.csv with a duplicated row, a foreign seed and policy, a cut row "
                    "and bad values: one line naming the line, nothing counted",
    "killed": "a run's .rrd/.mcap writers SIGKILLed after 1, 2 and 3 of 4 steps, then acevis recover (the "
              "MCAP must hold exactly the finished steps, the RRD must pass rerun rrd verify)",
}

FOUND = [
    "checkpoints: torch's refusal of a code-carrying pickle (and other torch errors) came through as a "
    "multi-line message (24 unclear errors); now one line, 'refused: it holds pickled objects other than tensors'",
    "checkpoints: a config with a negative count, weights whose shapes do not fit the config (with a matching "
    "hash) and a malformed calibration were returned by load_checkpoint/read_metadata as good (5 silent); now "
    "checked on load, naming the field",
    "cli: `acevis view --port -5` / `--port 70000` printed a traceback from viser's server thread and then hung; "
    "`acevis run --view --port 70000` likewise; now 'expected a port number 0-65535'",
    "cli: `acevis export-bag --seed -1` started the simulator and ended in a numpy traceback; now rejected by "
    "argparse",
    "mcap (before this suite): issue 11 measured 3 of 20 seeded byte flips of the sample episode loading as "
    "valid; the CRC checks of commit 21c5b52 fixed that, and this suite finds 0 of 25",
    "options (2026-12-24, the generated group's first run): 43 bad values accepted silently, all SimConfig "
    "(`--sim-far inf`, `--sim-friction 1e30`, `--sim-initial-view-target-height nan`, `--sim-workspace-center 1,inf`, "
    "noise, density, link height) on run/eval/export-bag, and `calibrate --polar-deg nan`; now bounded, naming the field",
    "summary (2026-12-24): of 30 one-bit flips in the MCAP summary, 9 were called 'already complete' by recover and "
    "15 raised protobuf TypeError/DecodeError tracebacks (the summary's copies of the schemas replaced the data "
    "section's); now the footer's summary CRC is checked, the data section's schemas win, 30 of 30 recover whole",
    "rrd (2026-12-24): a flipped bit could load with changed depth or mesh (Rerun's format has no checksums), abort "
    "the process inside Rerun's decoder, or raise a RuntimeError traceback; now per-step digests name damaged steps "
    "and leave them out, a child-process `rerun rrd verify` refuses frames that crash the decoder, other errors are one line",
    "episodes-csv (2026-12-24): a duplicated row, a seed outside the run and a policy not in it were counted "
    "(top-view 75 % of '4' episodes, truly 66.7 % of 3); bad values gave tracebacks; a cut row was blamed on 'a "
    "different configuration'; now one line naming the line",
]


def _commit() -> str:
    try:
        return subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10).stdout.strip() or "?"
    except OSError:
        return "?"


def _cpu() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "reliability.md"))
    ap.add_argument("--no-kill", action="store_true", help="skip the killed-run and killed-eval cases")
    args = ap.parse_args()
    t0 = time.perf_counter()
    outcomes: list[F.Outcome] = []
    seconds: dict[str, float] = {}
    groups = [g for g in F.GROUPS if not (args.no_kill and g == "killed")]
    with tempfile.TemporaryDirectory(prefix="acevis-fuzz-") as d:
        for g in groups:
            t = time.perf_counter()
            tmp = Path(d) / g
            tmp.mkdir()
            got = list(F.GROUPS[g](tmp))
            outcomes += got
            seconds[g] = time.perf_counter() - t
            n = Counter(o.kind for o in got)
            print(f"{g}: {len(got)} inputs, {dict(n)} ({seconds[g]:.0f} s)", file=sys.stderr, flush=True)
        orphans: tuple[int, int] | None = None
        if not args.no_kill:
            tmp = Path(d) / "orphans"
            tmp.mkdir()
            orphans = F.orphan_count(tmp)
            print(f"orphans: {orphans[1]} of {orphans[0]} workers alive after the parent's SIGKILL", file=sys.stderr)
    total = time.perf_counter() - t0
    text = render(outcomes, orphans, total, seconds)
    Path(args.out).write_text(text)
    print(f"wrote {args.out} ({len(outcomes)} inputs, {total:.0f} s)")
    failed = any(o.kind in F.BAD for o in outcomes) or (orphans is not None and orphans[1] > 0)
    return 1 if failed else 0


def render(outcomes: list[F.Outcome], orphans: tuple[int, int] | None, total: float, seconds: dict[str, float]) -> str:
    groups = list(dict.fromkeys(o.group for o in outcomes))
    head = "| group | inputs tried | " + " | ".join(c for _, c in COLUMNS) + " |"
    rows = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for g in [*groups, "total"]:
        sel = [o for o in outcomes if g == "total" or o.group == g]
        n = Counter(o.kind for o in sel)
        name = "**total**" if g == "total" else g
        rows.append(f"| {name} | {len(sel)} | " + " | ".join(str(n.get(k, 0)) for k, _ in COLUMNS) + " |")
    orphan_line = ("not run (--no-kill)" if orphans is None else
                   f"{orphans[1]} (SIGKILL of `acevis eval --workers 2` while both workers were busy: "
                   f"{orphans[0]} workers seen, {orphans[1]} still alive 15 s later)")
    bad = [o for o in outcomes if o.kind in F.BAD]
    lines = [
        "# Reliability under hostile inputs",
        "",
        "Regenerate with `.venv/bin/python scripts/fuzz_report.py` (writes this file). The cases live in",
        "`tests/fuzz_cases.py` with fixed seeds; `tests/test_fuzz_inputs.py` asserts the same cases in CI",
        "(with fewer MCAP variants) and `tests/test_record_recover.py` kills a run and recovers it.",
        "",
        f"Generated at commit `{_commit()}` on {_cpu()} ({total:.0f} s wall, "
        + ", ".join(f"{g} {s:.0f} s" for g, s in seconds.items()) + ").",
        "",
        *rows,
        "",
        f"Orphans after kill: {orphan_line}.",
        "",
        "A *clear error* is the expected exception type (or a non-zero exit) with a one-line message naming the",
        "file, field or value; a *flagged partial load* says it is partial (`truncated`/`corrupt` with the byte",
        "offset, a recovered prefix, a bag opened with `allow_truncated`) and holds exactly a prefix of what was",
        "written; *intact* means the flipped byte was one nothing reads (the load equals the original).",
        "*Silent wrong* is a load that claims to be good but differs from the original, or a bad value accepted;",
        "*code executed* is a pickle payload that created its marker file.",
        "",
        "## What each group tries",
        "",
        *[f"- **{g}**: {WHAT.get(g, '')}" for g in groups],
        "",
    ]
    if bad:
        lines += ["## Failures", "", *[f"- {o.group} / {o.case}: {o.kind}: {o.detail}" for o in bad], ""]
    lines += ["## Found when the suite was first run (fixed since)", "", *[f"- {f}" for f in FOUND], ""]
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
