"""Train the 6-DoF grasp detector of the baselines (GIGA-style) on shards written by ``acevis datagen``.

The same shards as ``acevis train``: every input TSDF of a labelled target pairs with all of its
labelled grasps, whatever their approach (the labels do not depend on the view). Loss as GIGA's:
BCE on quality, half-turn-symmetric rotation and width on the successful grasps. Writes OUT/last.pt
(resume with --resume), OUT/best.pt (best held-out AUC, Platt-calibrated on the held-out labels),
OUT/metrics.jsonl (per epoch, with AUC and top-1 success by approach tilt); --export copies best.pt
(and its .sha256) where acevis loads the shipped detector from.

examples:
  acevis datagen --scenes 3000 --seed 100000 --out data/ace_v2 --workers 2
  acevis train-6dof --data data/ace_v2 --out runs/grasp6d --time-budget-h 0.5 --threads 2
  acevis train-6dof --data data/ace_v2 --out runs/grasp6d --resume --export acevis/core/grasp6d/weights/grasp6d.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments
    from acevis.train.grasp6d import Grasp6DTrainConfig

    p.add_argument("--data", required=True, help="dataset directory (acevis datagen --out)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if it exists")
    p.add_argument("--export", default="", help="after training copy OUT/best.pt (+ .sha256) to this path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_arguments(p, Grasp6DTrainConfig, title="training")


def main(args: argparse.Namespace) -> int:
    from acevis.config import config_from_args
    from acevis.train.grasp6d import Grasp6DTrainConfig, Grasp6DTrainer

    cfg = config_from_args(Grasp6DTrainConfig, args)
    from acevis.config import prepare_out_dir

    prepare_out_dir(args.out)  # a file or an unwritable path: one line before any work
    if cfg.threads:
        import torch

        torch.set_num_threads(cfg.threads)
    tr = Grasp6DTrainer(args.data, args.out, cfg, resume=args.resume, show_progress=not args.quiet)
    n_par = sum(p.numel() for p in tr.net.parameters())
    print(f"train-6dof: {tr.data.ds.summary()} | {len(tr.data.train_tsdfs)} train / {len(tr.data.val_tsdfs)} held-out "
          f"TSDFs, {tr.steps_per_epoch} steps per epoch, {n_par} parameters")
    metrics = tr.run()
    print(json.dumps({k: v for k, v in metrics.items() if k != "by_tilt"}, indent=1))
    if args.export:
        from acevis.commands.train import export_checkpoint

        export_checkpoint(Path(args.out) / "best.pt", Path(args.export), "train-6dof")
    return 0
