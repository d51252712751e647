"""Training curves of an ``acevis train`` run (``metrics.jsonl``) as one PNG."""

from __future__ import annotations

import json
from pathlib import Path

from acevis.core.figures import save_figure


def plot_history(metrics_jsonl: str | Path, out_png: str | Path, title: str = "ACE-NBV training") -> Path:
    """Training loss terms, validation AUC / precision at q > 0.9 / accuracy and depth L1 (cm)
    against training steps (``acevis train`` writes it as ``OUT/training_curves.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in Path(metrics_jsonl).read_text().splitlines() if line.strip()]
    steps = [r["step"] for r in rows]
    fig, (t, a, b) = plt.subplots(1, 3, figsize=(15, 3.4))
    for key in ("loss", "quality", "rotation", "width", "depth"):
        t.plot(steps, [r.get("train", {}).get(key, float("nan")) for r in rows], marker="o", ms=3,
               lw=1.6 if key == "loss" else 0.9, label="total" if key == "loss" else key)
    t.set_xlabel("training step")
    t.set_yscale("log")
    t.grid(alpha=0.3)
    t.legend(fontsize=8)
    t.set_title("training loss (epoch mean)")
    for key, label in (("auc", "AUC"), ("precision_at_0.9", "precision at q > 0.9"), ("accuracy", "accuracy")):
        a.plot(steps, [r.get(key, float("nan")) for r in rows], marker="o", ms=3, label=label)
    bal = [r.get("balanced", {}).get("auc", float("nan")) for r in rows]
    a.plot(steps, bal, "--", marker="o", ms=3, label="AUC (balanced)")
    a.set_xlabel("training step")
    a.set_ylim(0.4, 1.0)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("grasp quality, held-out scenes")
    for key, label in (("depth_l1_unseen_target_m", "unseen views"), ("depth_l1_seen_target_m", "seen views")):
        b.plot(steps, [100 * r.get(key, float("nan")) for r in rows], marker="o", ms=3, label=label)
    b.axhline(1.0, color="k", lw=0.8, ls=":", label="target 1 cm")
    b.set_xlabel("training step")
    b.set_ylabel("depth L1 in the target bbox (cm)")
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    b.set_title("synthesised depth")
    fig.suptitle(title, fontsize=10)
    return _save(fig, out_png, dpi=110)


def plot_imagined_depth(model, ds, samples, out_png: str | Path, hw: tuple[int, int] = (60, 80)) -> Path:
    """For dataset ``samples`` (TSDF + grasp view): the true depth of the grasp view, the depth the
    model imagines there (``imagine_depth``, 'grid' and 'exact'), their difference inside the cube,
    and the imagined grasp-quality map of the view's centres."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from acevis.core.imagine import SceneFeatures, imagine_depth, predict_grasps_world, quality_maps

    intr = ds.intrinsics.scaled(hw[1], hw[0])
    fig, axes = plt.subplots(len(samples), 5, figsize=(15, 2.9 * len(samples)), squeeze=False)
    for r, s in enumerate(samples):
        t, v = int(ds.sample_tsdf[s]), int(ds.sample_view[s])
        sc = int(ds.tsdf_scene[t])
        T_wt = ds.scene_T_world_task[sc]
        with torch.no_grad():
            planes = model.encode(torch.as_tensor(ds.grid(t))[None, None])
        feats = SceneFeatures(planes, T_wt, ds.size)
        T_wc = T_wt @ ds.view_T_task_cam[v].astype(np.float64)
        grid = imagine_depth(model, feats, T_wc[None], intr, mode="grid")[0]
        exact = imagine_depth(model, feats, T_wc[None], intr, mode="exact")[0]
        true = ds.view_depth[v].astype(np.float32)
        ys = (np.arange(hw[0]) * true.shape[0] / hw[0]).astype(int)
        xs = (np.arange(hw[1]) * true.shape[1] / hw[1]).astype(int)
        true = true[np.ix_(ys, xs)]
        sl = ds.view_grasp_slice(v)
        c_world = ds.grasp_centre[sl].astype(np.float64) + T_wt[:3, 3]
        g = predict_grasps_world(model, feats, c_world, T_wc[None, :3, 2])
        qm = quality_maps(c_world, g["quality"], T_wc[None], intr)[0]
        lo, hi = np.nanpercentile(np.where(true > 0, true, np.nan), [1, 99])
        seen = "seen" if v in set(ds.tsdf_views[t].tolist()) else "unseen"
        for j, (img, title, kw) in enumerate((
            (true, f"true depth ({seen} view)", dict(vmin=lo, vmax=hi, cmap="viridis")),
            (np.where(grid > 0, grid, np.nan), "imagined depth (grid)", dict(vmin=lo, vmax=hi, cmap="viridis")),
            (np.where(exact > 0, exact, np.nan), "imagined depth (exact)", dict(vmin=lo, vmax=hi, cmap="viridis")),
            (np.where((exact > 0) & (true > 0), 100 * np.abs(exact - true), np.nan), "|error| (cm)", dict(vmin=0, vmax=3, cmap="magma")),
            (qm, "imagined quality map", dict(vmin=0, vmax=1, cmap="coolwarm")),
        )):
            im = axes[r, j].imshow(img, **kw)
            axes[r, j].set_title(title, fontsize=9)
            axes[r, j].axis("off")
            fig.colorbar(im, ax=axes[r, j], fraction=0.04)
    return _save(fig, out_png, dpi=100)


def _save(fig, out_png: str | Path, dpi: int) -> Path:
    """Lay out, write ``out_png`` (its folder created) and close ``fig``."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out, dpi=dpi)
    plt.close(fig)
    return out
