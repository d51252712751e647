"""Training the 6-DoF grasp network (:mod:`acevis.core.grasp6d`) on ``acevis datagen`` shards.

The shards' labels do not depend on the view that observes the scene (:mod:`acevis.train.labeller`),
so every input TSDF of a labelled target (single views and fused ones) pairs with *all* of that
target's labelled grasps, whatever their approach direction: one grasp = (centre, rotation built
from its grasp view and in-plane angle, width, label). GIGA's loss
(:func:`acevis.core.grasp6d.network.grasp6d_losses`), Adam, class-balanced grasps per TSDF, k x 90
deg rotations about the vertical (exact on the voxel grid). Validation on held-out scenes after
every epoch; ``out/last.pt`` (resumable), ``out/best.pt`` (best validation AUC, calibrated by Platt
scaling on the held-out labels) and ``out/metrics.jsonl``.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from acevis.core.grasp import rotation_from_view_angle
from acevis.core.grasp6d.checkpoint import grasp6d_from_checkpoint, load_grasp6d_checkpoint, save_grasp6d
from acevis.core.grasp6d.network import Grasp6DConfig, Grasp6DNet, grasp6d_losses
from acevis.train.batch import rot90_grid, rot90_pose
from acevis.train.dataset import GraspDataset, dataset_hash
from acevis.train.metrics import classification_metrics, top1_success

TRAIN6D_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "epochs": (1, 100_000, True), "batch_tsdfs": (1, 1024, True), "grasps_per_tsdf": (1, 4096, True),
    "lr": (1e-9, 1.0, False), "pos_fraction": (0.0, 1.0, False), "val_fraction": (0.0, 0.9, False),
    "val_max_tsdfs": (1, None, True), "max_steps": (0, None, True), "time_budget_h": (0.0, 1e4, False),
    "threads": (0, 1024, True), "seed": (0, 2**63 - 1, True), "hidden": (1, 4096, True),
    "feat_dim": (1, 1024, True), "unet_base": (1, 1024, True), "blocks": (0, 64, True),
    "log_every": (1, None, True), "max_shards": (0, None, True), "w_rotation": (0.0, 1e6, False),
    "w_width": (0.0, 1e6, False),
}
"""Bounds of :class:`Grasp6DTrainConfig`'s numbers (one-line errors)."""

TILT_BINS_DEG: tuple[float, ...] = (0.0, 15.0, 30.0, 45.0, 60.0, 90.0)
"""Approach tilt bins (degrees from straight down) of the per-tilt validation metrics."""


@dataclass
class Grasp6DTrainConfig:
    """Options of ``acevis train-6dof``."""

    epochs: int = 10
    """Passes over the training TSDFs."""
    batch_tsdfs: int = 16
    """Input TSDFs per step (each encoded once)."""
    grasps_per_tsdf: int = 32
    """Labelled grasps per TSDF per step (class balanced), from all of its target's grasp views."""
    lr: float = 3e-4
    """Adam learning rate (VGN: 3e-4)."""
    pos_fraction: float = 0.5
    """Share of positives among a TSDF's grasps when it has both."""
    augment: bool = True
    """Rotate samples by k x 90 deg about the vertical."""
    val_fraction: float = 0.1
    """Share of scenes held out (by seed, stable when shards are added)."""
    val_max_tsdfs: int = 400
    """Held-out TSDFs evaluated per epoch (all their target's grasps)."""
    w_rotation: float = 1.0
    """Weight of the rotation loss (positives)."""
    w_width: float = 1.0
    """Weight of the width loss (positives; squared error in units of the largest width)."""
    feat_dim: int = 32
    """Channels per tri-plane."""
    unet_base: int = 32
    """Channels of the plane U-Net's first level (doubling per level)."""
    hidden: int = 128
    """Width of the decoder's residual MLP."""
    blocks: int = 4
    """Residual blocks of the decoder."""
    max_steps: int = 0
    """Stop after this many steps in total (0 = no limit)."""
    time_budget_h: float = 0.0
    """Stop (after validating and saving) when this many hours have passed (0 = no limit)."""
    threads: int = 0
    """torch CPU threads (0 = torch's default)."""
    seed: int = 0
    """Seed of sampling, augmentation and initialisation."""
    device: str = "cpu"
    """Torch device."""
    log_every: int = 20
    """Steps between progress-bar updates."""
    max_shards: int = 0
    """Use only the first N shards (0 = all)."""
    init_from: str = ""
    """Fine-tune: start from this grasp6d checkpoint's weights (its architecture; fresh optimiser and
    step count), e.g. the shipped detector on new labels (``acevis datagen --approach-contact push``)."""

    def __post_init__(self) -> None:
        from acevis.config import check_device, check_ranges

        check_ranges(self, TRAIN6D_RANGES)
        check_device(self.device, "Grasp6DTrainConfig.device")


class Grasp6DData:
    """A :class:`GraspDataset` seen as (TSDF, all grasps of its target): task-frame grasp rotations
    ``(Ng, 3, 3)`` built once, each record's grasp range, and the scene split."""

    def __init__(self, ds: GraspDataset, val_fraction: float, seed: int = 0) -> None:
        self.ds = ds
        counts = np.diff(ds.view_grasp_start)
        grasp_view = np.repeat(np.arange(len(counts)), counts)
        approach = ds.view_T_task_cam[grasp_view, :3, 2].astype(np.float64)
        self.rotation = rotation_from_view_angle(approach, ds.grasp_angle.astype(np.float64)).astype(np.float32)
        n_rec = len(ds.scene_seed)
        self.rec_start = np.zeros(n_rec, np.int64)
        self.rec_end = np.zeros(n_rec, np.int64)
        first = np.full(n_rec, -1, np.int64)
        last = np.full(n_rec, -1, np.int64)
        for v, r in enumerate(ds.view_scene):
            if first[r] < 0:
                first[r] = v
            if v != last[r] + 1 and last[r] >= 0:
                raise ValueError(f"dataset: the grasp views of record {r} are not contiguous")
            last[r] = v
        ok = first >= 0
        self.rec_start[ok] = ds.view_grasp_start[first[ok]]
        self.rec_end[ok] = ds.view_grasp_start[last[ok] + 1]
        seeds = ds.scene_seed[ds.tsdf_scene].astype(np.uint64)
        h = (seeds * np.uint64(2654435761) + np.uint64(seed * 97 + 13)) % np.uint64(1000)
        is_val = h < np.uint64(round(val_fraction * 1000))
        has = (self.rec_end - self.rec_start)[ds.tsdf_scene] > 0
        tsdfs = np.arange(len(ds.tsdf_grid))
        self.train_tsdfs, self.val_tsdfs = tsdfs[~is_val & has], tsdfs[is_val & has]

    def grasps_of(self, t: int) -> NDArray[np.int64]:
        r = int(self.ds.tsdf_scene[t])
        return np.arange(self.rec_start[r], self.rec_end[r])

    def build(self, tsdfs: NDArray[np.integer], rng: np.random.Generator | None, G: int, pos_fraction: float = 0.5,
              augment: bool = False) -> dict[str, torch.Tensor]:
        """Tensors for TSDFs ``tsdfs``: ``grid (B, 1, R, R, R)``, ``centre (B, G, 3)`` normalised task
        frame, ``rotation (B, G, 3, 3)``, ``width, label, mask (B, G)``, ``tsdf (B,)``. ``rng=None``:
        every grasp of each target (padded), no augmentation."""
        ds, size = self.ds, self.ds.size
        per = []
        for t in np.asarray(tsdfs, np.int64):
            gi = self.grasps_of(int(t))
            if rng is not None:
                gi = _balanced(ds.grasp_label[gi], gi, G, pos_fraction, rng)
            grid = ds.grid(int(t))
            cen = ds.grasp_centre[gi].astype(np.float64)
            rot = self.rotation[gi].astype(np.float64)
            k = int(rng.integers(4)) if (rng is not None and augment) else 0
            if k:
                Tr = rot90_pose(k, size)
                grid = rot90_grid(grid, k)
                cen = cen @ Tr[:3, :3].T + Tr[:3, 3]
                rot = Tr[:3, :3] @ rot
            per.append((grid, cen, rot, ds.grasp_width[gi], ds.grasp_label[gi]))
        B = len(per)
        Gm = max([len(p[1]) for p in per] + [1])
        out = {"centre": np.zeros((B, Gm, 3), np.float32), "rotation": np.tile(np.eye(3, dtype=np.float32), (B, Gm, 1, 1)),
               "width": np.zeros((B, Gm), np.float32), "label": np.zeros((B, Gm), np.float32),
               "mask": np.zeros((B, Gm), bool)}
        for b, (_, cen, rot, wid, lab) in enumerate(per):
            n = len(lab)
            out["centre"][b, :n] = cen / size - 0.5
            out["rotation"][b, :n] = rot
            out["width"][b, :n] = wid
            out["label"][b, :n] = lab
            out["mask"][b, :n] = True
        t_out = {k: torch.from_numpy(v) for k, v in out.items()}
        t_out["grid"] = torch.from_numpy(np.stack([p[0] for p in per])[:, None])
        t_out["tsdf"] = torch.as_tensor(np.asarray(tsdfs, np.int64))
        return t_out


def _balanced(lab: NDArray, idx: NDArray[np.int64], G: int, pos_fraction: float, rng: np.random.Generator) -> NDArray[np.int64]:
    pos, neg = idx[lab > 0], idx[lab == 0]
    n_pos = int(round(G * pos_fraction)) if len(pos) and len(neg) else (G if len(pos) else 0)
    take = []
    if n_pos:
        take.append(rng.choice(pos, size=n_pos, replace=len(pos) < n_pos))
    if G - n_pos and len(neg):
        take.append(rng.choice(neg, size=G - n_pos, replace=len(neg) < G - n_pos))
    return np.concatenate(take) if take else idx[:0]


@torch.no_grad()
def predict_held_out(net: Grasp6DNet, data: Grasp6DData, tsdfs: NDArray[np.integer], batch: int = 8,
                     device: str | torch.device = "cpu") -> dict[str, NDArray]:
    """Every labelled grasp of ``tsdfs``' targets: raw quality ``q``, label ``y``, TSDF ``group``, the
    approach tilt ``tilt_deg`` (label's), and for positives the predicted approach's angle to the
    label's ``approach_err_deg`` (NaN for negatives)."""
    net.eval()
    qs, ys, gs, tilts, errs = [], [], [], [], []
    for i in range(0, len(tsdfs), batch):
        b = data.build(tsdfs[i : i + batch], None, 0)
        out = net(b["grid"].to(device), b["centre"].to(device))
        m = b["mask"]
        qs.append(out["quality_raw"].cpu()[m].numpy())
        ys.append(b["label"][m].numpy())
        gs.append(b["tsdf"][:, None].expand_as(m)[m].numpy())
        z = b["rotation"][..., :, 2]
        tilts.append(np.degrees(np.arccos(np.clip(-z[..., 2][m].numpy(), -1, 1))))
        cos = (out["rotation"].cpu()[..., :, 2] * z).sum(-1)[m].numpy()
        e = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        errs.append(np.where(b["label"][m].numpy() > 0.5, e, np.nan))
    cat = lambda x: np.concatenate(x) if x else np.zeros(0)  # noqa: E731
    return {"q": cat(qs), "y": cat(ys), "group": cat(gs).astype(np.int64), "tilt_deg": cat(tilts),
            "approach_err_deg": cat(errs)}


def held_out_metrics(p: dict[str, NDArray]) -> dict[str, Any]:
    """Classification and top-1 (per TSDF: the label of its highest-quality grasp) overall and per
    approach tilt bin, and the median approach error of positives."""
    q, y, g, tilt = p["q"], p["y"], p["group"], p["tilt_deg"]
    out: dict[str, Any] = classification_metrics(q, y) | top1_success(q, y, g)
    err = p["approach_err_deg"]
    out["approach_err_deg_median"] = float(np.nanmedian(err)) if np.isfinite(err).any() else float("nan")
    by = {}
    for lo, hi in zip(TILT_BINS_DEG[:-1], TILT_BINS_DEG[1:], strict=True):
        m = (tilt >= lo) & (tilt < hi)
        if m.any():
            by[f"{lo:g}-{hi:g}"] = classification_metrics(q[m], y[m]) | top1_success(q[m], y[m], g[m])
    out["by_tilt"] = by
    return out


def _sha256(path: str | Path) -> str:
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


RESUME_FIXED = ("val_fraction", "val_max_tsdfs", "seed", "max_shards")
"""Options ``--resume`` must keep (the held-out split and the measured subset)."""


class Grasp6DTrainer:
    """See the module docstring; ``run()`` returns the last validation metrics."""

    def __init__(self, data: str | Path, out: str | Path, cfg: Grasp6DTrainConfig, resume: bool = False,
                 show_progress: bool = True) -> None:
        self.cfg, self.out, self.data_dir = cfg, Path(out), Path(data)
        self.out.mkdir(parents=True, exist_ok=True)
        self.show_progress = show_progress
        torch.manual_seed(cfg.seed)
        ds = GraspDataset.load(self.data_dir, cfg.max_shards or None)
        self.data = Grasp6DData(ds, cfg.val_fraction, cfg.seed)
        if len(self.data.train_tsdfs) == 0:
            raise ValueError(f"train-6dof: no training TSDFs in {self.data_dir} (val_fraction={cfg.val_fraction} took them all)")
        self.data_hash = dataset_hash(self.data_dir)
        self.device = torch.device(cfg.device)
        self.rng = np.random.default_rng(cfg.seed)
        self.epoch, self.step, self.elapsed, self.best_auc = 0, 0, 0.0, -1.0
        self.metrics_before: dict[str, Any] = {}
        """With ``init_from``: the starting network's held-out metrics (epoch 0 of metrics.jsonl)."""
        self.init_from_sha256: str | None = None
        """SHA-256 of the ``init_from`` file when training started (kept through ``--resume``: the file may
        have been overwritten since, e.g. by ``--export`` to the same path)."""
        last = self.out / "last.pt"
        if resume and last.is_file():
            from acevis.train.resume import check_resume_config

            obj = load_grasp6d_checkpoint(last)
            check_resume_config(obj.get("meta", {}).get("train_config"), cfg, RESUME_FIXED, last, "train-6dof")
            self.net = grasp6d_from_checkpoint(obj, last).to(self.device)
            self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
            ex = obj.get("extra", {})
            if "optimizer" in ex:
                self.opt.load_state_dict(ex["optimizer"])
            self.epoch, self.step = int(ex.get("epoch", 0)), int(ex.get("step", 0))
            self.elapsed, self.best_auc = float(ex.get("elapsed", 0.0)), float(ex.get("best_auc", -1.0))
            if ex.get("rng"):
                self.rng.bit_generator.state = json.loads(ex["rng"])
            self.init_from_sha256 = obj.get("meta", {}).get("init_from_sha256")
        elif cfg.init_from:
            self.net = self._initial_network(Path(cfg.init_from), ds.resolution)
            self.init_from_sha256 = _sha256(cfg.init_from)
            self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)
        else:
            self.net = Grasp6DNet(Grasp6DConfig(resolution=ds.resolution, feat_dim=cfg.feat_dim, unet_base=cfg.unet_base,
                                             hidden=cfg.hidden, blocks=cfg.blocks)).to(self.device)
            self.opt = torch.optim.Adam(self.net.parameters(), lr=cfg.lr)

    def _initial_network(self, path: Path, resolution: int) -> Grasp6DNet:
        """The network of ``path`` to fine-tune (its architecture wins over the config's; its calibration
        is dropped: best.pt is recalibrated on the new held-out labels)."""
        from acevis.core.model.calibration import QualityCalibration

        net = grasp6d_from_checkpoint(load_grasp6d_checkpoint(path), path).to(self.device)
        if net.cfg.resolution != resolution:
            raise ValueError(f"train-6dof: --init-from {path} is a {net.cfg.resolution}^3 network, the data in "
                             f"{self.data_dir} has {resolution}^3 TSDFs")
        net.calibration = QualityCalibration()
        return net

    @property
    def steps_per_epoch(self) -> int:
        return max(1, math.ceil(len(self.data.train_tsdfs) / self.cfg.batch_tsdfs))

    def train_step(self, tsdfs: NDArray[np.int64]) -> dict[str, float]:
        self.net.train()
        c = self.cfg
        b = self.data.build(tsdfs, self.rng, c.grasps_per_tsdf, c.pos_fraction, c.augment)
        b = {k: v.to(self.device) for k, v in b.items()}
        out = self.net(b["grid"], b["centre"])
        terms = grasp6d_losses(out, b["label"], b["rotation"], b["width"], b["mask"], c.w_rotation, c.w_width,
                               self.net.cfg.w_max)
        self.opt.zero_grad(set_to_none=True)
        terms["total"].backward()
        torch.nn.utils.clip_grad_norm_(self.net.parameters(), 10.0)
        self.opt.step()
        self.step += 1
        return {k: float(v.item()) for k, v in terms.items()}

    def held_out(self) -> dict[str, NDArray]:
        idx = self.data.val_tsdfs
        if len(idx) > self.cfg.val_max_tsdfs:
            idx = np.sort(np.random.default_rng(1234).choice(idx, self.cfg.val_max_tsdfs, replace=False))
        return predict_held_out(self.net, self.data, idx, device=self.device)

    def _meta(self, metrics: dict[str, Any]) -> dict[str, Any]:
        from acevis.provenance import git_commit

        return {"data_hash": self.data_hash, "data_dir": str(self.data_dir), "data_summary": self.data.ds.summary(),
                "train_config": asdict(self.cfg), "epoch": self.epoch, "step": self.step,
                "train_hours": self.elapsed / 3600.0, "metrics": metrics, "git_commit": git_commit(),
                "init_from_sha256": self.init_from_sha256,
                "metrics_before": self.metrics_before,
                "torch": torch.__version__, "threads": torch.get_num_threads(),
                "train_tsdfs": int(len(self.data.train_tsdfs)), "val_tsdfs": int(len(self.data.val_tsdfs))}

    def _save(self, metrics: dict[str, Any], pred: dict[str, NDArray]) -> None:
        from acevis.core.model.calibration import QualityCalibration, fit_platt

        extra = {"optimizer": self.opt.state_dict(), "epoch": self.epoch, "step": self.step, "elapsed": self.elapsed,
                 "best_auc": self.best_auc, "rng": json.dumps(self.rng.bit_generator.state)}
        save_grasp6d(self.out / "last.pt", self.net, self._meta(metrics), extra=extra, write_sidecar=False)
        auc = float(metrics.get("auc", float("nan")))
        if (auc == auc and auc > self.best_auc) or not (self.out / "best.pt").exists():
            self.best_auc = max(self.best_auc, auc if auc == auc else -1.0)
            cal = fit_platt(pred["q"], pred["y"]) if len(np.unique(pred["y"])) == 2 else QualityCalibration()
            cal.info = {"data": "held-out labels (floating-hand physics)", "n": int(len(pred["y"])),
                        "positive_rate": float(np.mean(pred["y"])) if len(pred["y"]) else float("nan")}
            keep = self.net.calibration
            self.net.calibration = cal
            save_grasp6d(self.out / "best.pt", self.net, self._meta(metrics))
            self.net.calibration = keep

    def run(self) -> dict[str, Any]:
        from tqdm import tqdm

        c = self.cfg
        (self.out / "train_config.json").write_text(json.dumps(asdict(c), indent=2))
        metrics: dict[str, Any] = {}
        t0 = time.perf_counter() - self.elapsed
        if c.init_from and self.step == 0 and not (self.out / "metrics.jsonl").exists():
            start = held_out_metrics(self.held_out())  # the starting network on the same held-out TSDFs
            start.update({"epoch": 0, "step": 0, "hours": 0.0, "init_from": c.init_from})
            with open(self.out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(start) + "\n")
        if c.init_from and (self.out / "metrics.jsonl").exists():
            first = json.loads((self.out / "metrics.jsonl").read_text().splitlines()[0])
            self.metrics_before = {k: v for k, v in first.items() if k != "by_tilt"} if first.get("epoch") == 0 else {}
        stop = bool((c.max_steps and self.step >= c.max_steps) or (c.time_budget_h and self.elapsed > c.time_budget_h * 3600))
        while self.epoch < c.epochs and not stop:
            order = self.rng.permutation(self.data.train_tsdfs)
            spe = self.steps_per_epoch
            bar = tqdm(range(spe), desc=f"epoch {self.epoch + 1}/{c.epochs}", disable=not self.show_progress,
                       dynamic_ncols=True, mininterval=5.0)
            run: dict[str, float] = {}
            for s in bar:
                logs = self.train_step(order[s * c.batch_tsdfs : (s + 1) * c.batch_tsdfs])
                for k, v in logs.items():
                    run[k] = 0.9 * run.get(k, v) + 0.1 * v
                if s % c.log_every == 0:
                    bar.set_postfix({k: f"{v:.3f}" for k, v in run.items()})
                self.elapsed = time.perf_counter() - t0
                if (c.max_steps and self.step >= c.max_steps) or (c.time_budget_h and self.elapsed > c.time_budget_h * 3600):
                    stop = True
                    break
            bar.close()
            self.epoch += 1
            pred = self.held_out()
            metrics = held_out_metrics(pred)
            metrics.update({"epoch": self.epoch, "step": self.step, "hours": self.elapsed / 3600,
                            "train": {k: round(v, 5) for k, v in run.items()}})
            with open(self.out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(metrics) + "\n")
            self._save(metrics, pred)
            if self.show_progress:
                print(f"epoch {self.epoch}: " + ", ".join(
                    f"{k}={metrics[k]:.3f}" for k in ("auc", "precision_at_0.9", "top1", "top1_oracle",
                                                       "approach_err_deg_median") if isinstance(metrics.get(k), float)))
        return metrics
