"""Train the ACE-NBV model on shards written by ``acevis datagen``.

Loss of the paper (Sec. 4.4): BCE on grasp quality, half-turn-symmetric rotation and width on
positives, L1 on NeuS-rendered depth; Adam 2e-4, 128 grasps per step. Writes OUT/last.pt (resume
with --resume), OUT/best.pt (best validation AUC), OUT/metrics.jsonl; --export copies best.pt (and
its .sha256) where acevis loads the default model from.

examples:
  acevis train --data data/ace --out runs/ace --epochs 20
  acevis train --data data/ace --out runs/ace --evaluate runs/ace/best.pt   held-out metrics only
  acevis train --data data/ace --out runs/ace --resume --export acevis/core/model/weights/ace_nbv.pt
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from acevis.train.trainer import TrainConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments
    from acevis.train.trainer import TrainConfig

    p.add_argument("--data", required=True, help="dataset directory (acevis datagen --out)")
    p.add_argument("--out", required=True, help="run directory (checkpoints, metrics.jsonl)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if it exists")
    p.add_argument("--export", default="", help="after training copy OUT/best.pt (+ .sha256) to this path")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--evaluate", default="", metavar="CHECKPOINT",
                   help="do not train: evaluate CHECKPOINT on every held-out sample of --data, write OUT/eval.json")
    add_config_arguments(p, TrainConfig, title="training")


def main(args: argparse.Namespace) -> int:
    from acevis.config import config_from_args
    from acevis.train.trainer import TrainConfig, Trainer

    cfg = config_from_args(TrainConfig, args)
    from acevis.config import prepare_out_dir

    prepare_out_dir(args.out)  # a file or an unwritable path: one line before any work
    if cfg.threads:  # this command is the process's entry point: the one place its thread count is set
        import torch

        torch.set_num_threads(cfg.threads)
    if args.evaluate:
        return _evaluate(args, cfg)
    tr = Trainer(args.data, args.out, cfg, resume=args.resume, show_progress=not args.quiet)
    print(f"train: {tr.ds.summary()} | {len(tr.train_idx)} train / {len(tr.val_idx)} val samples, "
          f"{tr.steps_per_epoch} steps per epoch, model {tr.model.count_parameters()} parameters")
    metrics = tr.run()
    print(json.dumps({k: v for k, v in metrics.items() if k != "by_type"}, indent=1))
    curves = _plot_curves(Path(args.out))
    if curves is not None:
        print(f"train: curves in {curves}")
    if args.export:
        export_checkpoint(Path(args.out) / "best.pt", Path(args.export), "train")
    return 0


def export_checkpoint(src: Path, dst: Path, who: str) -> None:
    """Copy a run's ``best.pt`` to ``dst`` with its ``.sha256`` sidecar (naming the new file)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, dst)
    digest = src.with_name(src.name + ".sha256").read_text().split()[0]
    dst.with_name(dst.name + ".sha256").write_text(f"{digest}  {dst.name}\n")
    print(f"{who}: exported {src} -> {dst}")


def _plot_curves(out: Path) -> Path | None:
    """``out/training_curves.png`` from ``out/metrics.jsonl`` (None when no epoch finished, or
    without matplotlib, which comes with the eval and viewer extras)."""
    metrics = out / "metrics.jsonl"
    if not metrics.is_file() or not metrics.read_text().strip():
        return None
    try:
        from acevis.train.plots import plot_history

        return plot_history(metrics, out / "training_curves.png", title=f"ACE-NBV training: {out.name}")
    except ImportError as e:
        print(f"train: no training_curves.png ({e}; pip install 'acevis[eval]')")
        return None


def _evaluate(args: argparse.Namespace, cfg: TrainConfig) -> int:
    import time

    from acevis.core.model import load_model
    from acevis.train.dataset import GraspDataset, dataset_hash
    from acevis.train.evaluate import validation_metrics

    model = load_model(args.evaluate)
    ds = GraspDataset.load(args.data, cfg.max_shards or None)  # --max-shards fixes the held-out set while shards are added
    _, val = ds.split_by_scene(cfg.val_fraction, cfg.seed)
    if len(val) == 0:
        raise SystemExit(f"acevis train --evaluate: no held-out samples in {args.data} (--val-fraction {cfg.val_fraction})")
    t0 = time.perf_counter()
    m = validation_metrics(model, ds, val, max_rays=cfg.val_rays)
    m.update(checkpoint=str(args.evaluate), checkpoint_hash=model.checkpoint_hash, data_hash=dataset_hash(args.data),
             max_shards=cfg.max_shards,
             data_summary=ds.summary(), seconds=time.perf_counter() - t0)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval.json").write_text(json.dumps(m, indent=1))
    print(json.dumps({k: v for k, v in m.items() if k not in ("by_type", "data_summary")}, indent=1))
    print("top-1 success by pair type (label of the highest-quality grasp per sample; oracle = any positive): "
          + ", ".join(f"{k} {v['top1']:.3f} (oracle {v['top1_oracle']:.3f}, {v['top1_groups']} samples)" for k, v in m["by_type"].items()))
    return 0
