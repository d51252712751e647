#!/usr/bin/env python
"""Appendix B of the ACE-NBV paper: is a grasp better predicted from the view it is made from?

The model gets a TSDF fused from one depth image and predicts grasps along a grasp view. When the
observation view *is* the grasp view (front-observe-front-grasp pairs) accuracy should be higher
than when the TSDF comes from another view (front-observe-side-grasp). The pairs come from
``acevis datagen`` shards; by default the scenes the trainer held out for validation (never trained
on). Prints the table and writes a bar plot plus a few qualitative cases (the grasp view's depth
with grasp centres coloured by predicted quality, from the same view vs from another view).

usage:
  .venv/bin/python scripts/intuition_experiment.py --data data/ace_v1 [--checkpoint PATH] [--out docs/model]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", required=True, help="dataset directory (acevis datagen --out)")
    ap.add_argument("--checkpoint", default=None, help="model checkpoint (default: the shipped one)")
    ap.add_argument("--out", default="docs/model", help="where the plots and JSON go")
    ap.add_argument("--split", choices=("val", "all"), default="val", help="held-out scenes (as the trainer splits) or all")
    ap.add_argument("--val-fraction", type=float, default=0.1, help="the trainer's --val-fraction")
    ap.add_argument("--max-samples", type=int, default=600, help="samples per pair type at most")
    ap.add_argument("--cases", type=int, default=3, help="qualitative cases to draw")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(args.threads)
    from acevis.core.model import load_model
    from acevis.train.dataset import GraspDataset
    from acevis.train.evaluate import predict_samples
    from acevis.train.metrics import classification_metrics

    model = load_model(args.checkpoint)
    ds = GraspDataset.load(args.data)
    idx = ds.split_by_scene(args.val_fraction)[1] if args.split == "val" else np.arange(ds.n_samples)
    rng = np.random.default_rng(0)
    groups = {}
    for k, name in ((0, "same view (front-observe-front-grasp)"), (1, "other view (front-observe-side-grasp)")):
        sel = idx[ds.sample_type[idx] == k]
        if len(sel) > args.max_samples:
            sel = np.sort(rng.choice(sel, args.max_samples, replace=False))
        p = predict_samples(model, ds, sel, depth=False)
        groups[name] = (sel, p, classification_metrics(p["q"], p["y"]))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    keys = ("n", "positive_rate", "accuracy", "precision", "recall", "auc", "precision_at_0.9", "n_at_0.9")
    print(f"{'observation view vs grasp view':40s} " + " ".join(f"{k:>16s}" for k in keys))
    for name, (_, _, m) in groups.items():
        print(f"{name:40s} " + " ".join(f"{m[k]:16.3f}" if isinstance(m[k], float) else f"{m[k]:16d}" for k in keys))
    (out / "intuition.json").write_text(json.dumps({n: m for n, (_, _, m) in groups.items()}, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    shown = ("accuracy", "precision", "recall", "auc")
    x = np.arange(len(shown))
    for i, (name, (_, _, m)) in enumerate(groups.items()):
        ax.bar(x + (i - 0.5) * 0.38, [m[k] for k in shown], 0.38, label=name.split(" (")[0])
    ax.set_xticks(x, shown)
    ax.set_ylim(0, 1)
    ax.set_ylabel("held-out grasps")
    ax.set_title("Grasp prediction: observation view = grasp view vs another view")
    ax.legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "intuition.png", dpi=120)
    print(f"wrote {out / 'intuition.png'}")

    # qualitative: one grasp view, predicted from its own TSDF and from another view's TSDF
    same = groups["same view (front-observe-front-grasp)"][0]
    other = {int(ds.sample_view[s]): s for s in groups["other view (front-observe-side-grasp)"][0]}
    cases = [s for s in same if int(ds.sample_view[s]) in other and ds.grasp_label[ds.view_grasp_slice(int(ds.sample_view[s]))].sum() >= 2]
    cases = cases[: args.cases]
    if cases:
        fig, axes = plt.subplots(len(cases), 3, figsize=(10, 3.1 * len(cases)), squeeze=False)
        intr = ds.intrinsics
        for r, s in enumerate(cases):
            v = int(ds.sample_view[s])
            pair = [s, other[v]]
            preds = [predict_samples(model, ds, np.array([p]), depth=False) for p in pair]
            sl = ds.view_grasp_slice(v)
            T = ds.view_T_task_cam[v].astype(np.float64)
            c = ds.grasp_centre[sl].astype(np.float64)
            pc = (c - T[:3, 3]) @ T[:3, :3]
            u = intr.fx * pc[:, 0] / pc[:, 2] + intr.cx
            w = intr.fy * pc[:, 1] / pc[:, 2] + intr.cy
            depth = ds.view_depth[v].astype(np.float32)
            titles = ["ground truth (physics)", "predicted from the grasp view", "predicted from another view"]
            colours = [ds.grasp_label[sl].astype(float), preds[0]["q"], preds[1]["q"]]
            for j in range(3):
                a = axes[r, j]
                a.imshow(np.where(depth > 0, depth, np.nan), cmap="gray")
                sc = a.scatter(u, w, c=colours[j], cmap="coolwarm", vmin=0, vmax=1, s=14, edgecolors="k", linewidths=0.3)
                a.set_title(titles[j], fontsize=9)
                a.axis("off")
            fig.colorbar(sc, ax=axes[r].tolist(), fraction=0.02)
        fig.savefig(out / "intuition_cases.png", dpi=110)
        print(f"wrote {out / 'intuition_cases.png'}")
    # what the depth branch imagines for held-out grasp views never fused into the input
    from acevis.train.plots import plot_imagined_depth

    unseen = [s for s in idx if ds.sample_type[s] == 1][:3]
    if unseen:
        print(f"wrote {plot_imagined_depth(model, ds, unseen, out / 'imagined_depth.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
