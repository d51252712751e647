"""Held-out evaluation of a model on dataset samples: grasp-quality classification (overall and per
pair type) and depth L1 of the synthesised views inside the target bbox (seen / unseen views)."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from acevis.core.model import ACENBVModel
from acevis.train.batch import BatchBuilder
from acevis.train.dataset import PAIR_TYPES, GraspDataset
from acevis.train.metrics import classification_metrics, top1_success


@torch.no_grad()
def predict_samples(model: ACENBVModel, ds: GraspDataset, idx: np.ndarray, batch_samples: int = 8,
                    max_rays: int = 64, device: str | torch.device = "cpu", seed: int = 4321,
                    depth: bool = True) -> dict[str, Any]:
    """Run the model on every grasp of the samples ``idx`` (and up to ``max_rays`` rays per sample
    whose true point lies in the target bbox). Returns flat arrays: ``q, y, ptype, sample`` per grasp
    and ``depth_err_m, depth_unseen`` per ray."""
    model.eval()
    builder = BatchBuilder(ds, augment=False, seed=seed)
    qs, ys, ts, ss, errs, unseen = [], [], [], [], [], []
    for i in range(0, len(idx), batch_samples):
        b = builder.build(idx[i : i + batch_samples], train=False, all_grasps=True, rays="target",
                          max_rays=max_rays).to(device)
        planes = model.encode(b.grids)
        pred = model.predict_grasps(planes, b.g_centre, b.g_view)
        m = b.g_mask
        qs.append(pred["quality"][m].cpu().numpy())
        ys.append(b.g_label[m].cpu().numpy())
        ts.append(b.ptype[:, None].expand_as(m)[m].cpu().numpy())
        ss.append(b.sample[:, None].expand_as(m)[m].cpu().numpy())
        if depth and model.cfg.use_nvs and bool(b.r_mask.any()):
            r = model.render(planes, b.r_o, b.r_d, training=True, perturb=False)
            ok = b.r_mask & r["hit"]
            e = (r["depth"] - b.r_depth).abs() * ds.size
            errs.append(e[ok].cpu().numpy())
            unseen.append(b.unseen[:, None].expand_as(ok)[ok].cpu().numpy())
    cat = lambda x, dt=np.float64: np.concatenate(x) if x else np.zeros(0, dt)  # noqa: E731
    return {"q": cat(qs), "y": cat(ys), "ptype": cat(ts, np.int64), "sample": cat(ss, np.int64),
            "depth_err_m": cat(errs), "depth_unseen": cat(unseen, bool)}


def summarise(p: dict[str, Any]) -> dict[str, Any]:
    """Metrics of :func:`predict_samples` output: classification and top-1 success
    (:func:`acevis.train.metrics.top1_success`, per sample) overall and per pair type,
    classification on a class-balanced resample; depth L1 (m) on seen / unseen views."""
    q, y, t = p["q"], p["y"], p["ptype"]
    s = p["sample"]
    out: dict[str, Any] = classification_metrics(q, y) | top1_success(q, y, s)
    out["by_type"] = {PAIR_TYPES[k]: classification_metrics(q[t == k], y[t == k]) | top1_success(q[t == k], y[t == k], s[t == k])
                      for k in range(len(PAIR_TYPES)) if (t == k).any()}
    pos, neg = np.flatnonzero(y > 0.5), np.flatnonzero(y <= 0.5)
    if len(pos) and len(neg):
        rng = np.random.default_rng(0)
        n = min(len(pos), len(neg))
        sel = np.concatenate([rng.choice(pos, n, replace=False), rng.choice(neg, n, replace=False)])
        out["balanced"] = classification_metrics(q[sel], y[sel])
    e, u = p["depth_err_m"], p["depth_unseen"]
    for name, mask in (("unseen", u), ("seen", ~u)):
        out[f"depth_l1_{name}_target_m"] = float(e[mask].mean()) if mask.any() else float("nan")
        out[f"depth_rays_{name}"] = int(mask.sum())
    out["val_samples"] = int(len(np.unique(p["sample"])))
    return out


def validation_metrics(model: ACENBVModel, ds: GraspDataset, idx: np.ndarray, batch_samples: int = 8,
                       max_rays: int = 64, device: str | torch.device = "cpu") -> dict[str, Any]:
    """The model's held-out metrics on dataset samples ``idx``: :func:`summarise` of
    :func:`predict_samples` (not :func:`acevis.eval.evaluate`, which runs closed-loop episodes)."""
    return summarise(predict_samples(model, ds, idx, batch_samples, max_rays, device))
