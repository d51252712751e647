"""Generate ground-truth grasp data in SAPIEN for training the ACE-NBV model.

Scenes are seeded packed clutter; per target object, grasp views around it get grasp labels
from floating-hand trials (after label-preserving geometric rejection) and noise-free depth (the
synthesis targets); every view, grasp and observation-only, is rendered at the evaluation
resolution with the evaluation's depth noise and fused into input TSDFs. Output: shards
``OUT/shard_*.npz`` + ``OUT/manifest.json``; rerunning skips finished shards (resumable, also
on another machine: copy OUT, or regenerate it, the shards are deterministic).

examples:
  acevis datagen --scenes 3000 --seed 100000 --out data/ace_v2 --workers 2
  acevis datagen --scenes 20000 --seed 100000 --out data/ace_v2 --ray auto   # a Ray cluster (ray start --head first)
"""

from __future__ import annotations

import argparse
import json


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments, int_at_least
    from acevis.train.datagen import DatagenConfig

    p.add_argument("--out", required=True, help="output directory (shards + manifest.json)")
    p.add_argument("--workers", type=int_at_least(0), default=1,
                   help="worker processes, one SAPIEN world each (default 1; 0 = in this process; with --ray: actors)")
    p.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="run the shards on a Ray cluster: 'auto' (a running cluster), 'local', or host:port")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_arguments(p, DatagenConfig, title="data generation")


def main(args: argparse.Namespace) -> int:
    from acevis.config import config_from_args
    from acevis.train.datagen import DatagenConfig, run_datagen

    cfg = config_from_args(DatagenConfig, args)
    from acevis.config import prepare_out_dir

    prepare_out_dir(args.out)  # a file or an unwritable path: one line before any work
    tot = run_datagen(cfg, args.out, workers=args.workers, show_progress=not args.quiet, ray=args.ray)
    print(json.dumps(tot, indent=1))
    print(f"datagen: {tot['labels']} labels ({tot['positives']} positive, {tot['physics_trials']} physics trials), "
          f"{tot['samples']} training pairs, in {tot['seconds']:.0f} s = {tot['labels_per_s']:.1f} labels/s, "
          f"{tot['physics_trials_per_s']:.1f} trials/s; {tot['shards_written']} shards written, "
          f"{tot['shards_skipped']} already there")
    return 0
