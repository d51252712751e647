"""Recover the recordings of a killed or damaged run as complete, readable files.

A run killed mid-episode (SIGKILL, power loss, out of memory) leaves episode.mcap without its
summary and footer and episode.rrd without the footer that `rerun rrd verify` requires; either may
end in a half-written chunk. `acevis record.open` still reads the finished steps of such an MCAP,
but indexed readers (Foxglove, `rerun mcap convert`, `mcap info`) and the Rerun tools need
complete files. This command keeps the longest readable prefix of each file and writes it back
complete:

  episode.mcap -> episode.recovered.mcap   every record before the first missing or damaged one
                                           (CRCs checked), rewritten with summary, footer and CRCs
  episode.rrd  -> episode.recovered.rrd    every complete frame, re-encoded by `rerun rrd merge`;
                                           it must pass `rerun rrd verify`

It prints, per file, the messages/frames and steps kept and the bytes dropped. The original is
never changed; with --in-place the recovered copy takes its name and the original is kept as
NAME.orig. Files that are already complete are left alone. A bag (ROS 2 session in MCAP) is
recovered like an episode (its depth frames are counted); `acevis run --source bag:PATH
--allow-truncated` uses a damaged bag without recovering it first.

Exit status: 0 when every file is complete or was recovered, 1 when one could not be, 2 when PATH
is not a run folder, .mcap or .rrd.

examples:
  acevis recover out/ep0                     both files of a killed run
  acevis recover out/ep0/episode.mcap        one file
  acevis recover out/ep0 --in-place          replace them (originals kept as *.orig)
"""

from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("paths", nargs="+", metavar="PATH", help="a run folder (episode.mcap, episode.rrd), a .mcap or a .rrd")
    p.add_argument("--in-place", action="store_true",
                   help="give the recovered copy the original's name (the original is kept as NAME.orig)")


def main(args: argparse.Namespace) -> int:
    from acevis.record.recover import RecoverError, recover_file, targets

    files = []
    for p in args.paths:
        try:
            files += targets(p)
        except RecoverError as e:
            print(f"acevis recover: error: {e}", file=sys.stderr)
            return 2
    failed = 0
    for f in files:
        try:
            rec = recover_file(f, in_place=args.in_place)
        except RecoverError as e:
            print(f"acevis recover: error: {e}", file=sys.stderr)
            failed += 1
            continue
        except OSError as e:  # unreadable file, full disk, read-only folder
            print(f"acevis recover: error: {f}: {e.strerror or e}", file=sys.stderr)
            failed += 1
            continue
        print(rec.summary(), flush=True)
    return 1 if failed else 0
