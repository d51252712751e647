"""Training of the ACE-NBV model on ``acevis datagen`` shards (loss of Sec. 4.4, Adam 2e-4).

One step: ``batch_samples`` samples (an input TSDF + a grasp view), each encoded *once*, with
``grasps_per_sample`` class-balanced grasps and ``rays_per_sample`` depth rays of its grasp view
(128 grasps and 256 rays per step with the defaults). Validation on held-out scenes after every
epoch; ``out/last.pt`` (with optimizer state, for ``--resume``), ``out/best.pt`` (best validation
AUC) and ``out/metrics.jsonl`` are written as it goes.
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

from acevis.core.model import ACENBVModel, ModelConfig, save_checkpoint
from acevis.core.model.checkpoint import load_checkpoint, model_from_checkpoint
from acevis.provenance import git_commit
from acevis.train.batch import Batch, BatchBuilder
from acevis.train.dataset import GraspDataset, dataset_hash, shard_paths
from acevis.train.evaluate import validation_metrics
from acevis.train.losses import LossWeights, depth_loss, grasp_losses, total_loss

TRAIN_RANGES: dict[str, tuple[float | None, float | None, bool]] = {
    "epochs": (1, 100_000, True), "batch_size": (1, 8192, True), "grasps_per_sample": (1, 4096, True),
    "rays_per_sample": (1, 4096, True), "lr": (1e-9, 1.0, False), "lr_patience": (0, 10_000, True),
    "weight_decay": (0.0, 1.0, False), "pos_fraction": (0.0, 1.0, False), "val_fraction": (0.0, 1.0, False),
    "val_max_samples": (1, None, True), "val_rays": (1, 4096, True), "depth_curriculum_steps": (0, None, True),
    "w_quality": (0.0, 1e6, False), "w_rotation": (0.0, 1e6, False), "w_width": (0.0, 1e6, False),
    "w_depth": (0.0, 1e6, False), "target_ray_fraction": (0.0, 1.0, False), "variance_lr_scale": (1e-6, 1e6, False),
    "max_steps_per_epoch": (0, None, True), "max_steps": (0, None, True), "time_budget_h": (0.0, 1e4, False),
    "threads": (0, 1024, True), "seed": (0, 2**63 - 1, True), "grasp_hidden": (1, 4096, True),
    "log_every": (1, None, True), "max_shards": (0, None, True),
}
"""Bounds of :class:`TrainConfig`'s numbers (``acevis train --batch-size 0`` and the like: one line)."""


@dataclass
class TrainConfig:
    """Options of ``acevis train``."""

    epochs: int = 20
    """Passes over the training grasps."""
    batch_size: int = 128
    """Grasps per step (paper: 128): batch_size / grasps_per_sample samples, each TSDF encoded once."""
    grasps_per_sample: int = 16
    """Grasps per sample (class balanced: positives and negatives)."""
    rays_per_sample: int = 32
    """Depth rays per sample for the synthesis loss (256 per step by default; the paper samples 128
    rays of a depth image per batch). Each ray costs 64 + 4 x 32 SDF evaluations."""
    lr: float = 2e-4
    """Adam learning rate (paper: 2e-4)."""
    lr_schedule: str = "constant"
    """'constant' (the paper), or 'plateau': halve the learning rate when the validation AUC has not
    improved for ``lr_patience`` epochs (down to lr / 16)."""
    lr_patience: int = 3
    """Epochs without a better validation AUC before a 'plateau' step."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    pos_fraction: float = 0.5
    """Fraction of positives among a sample's grasps (class balancing), when it has both."""
    augment: bool = True
    """Rotate samples by k x 90 deg about the vertical (exact on the voxel grid)."""
    val_fraction: float = 0.1
    """Share of scenes held out for validation."""
    val_max_samples: int = 200
    """Validation samples evaluated per epoch (all their grasps)."""
    val_rays: int = 64
    """Depth rays inside the target bbox per validation sample."""
    depth_curriculum_steps: int = 1500
    """Near/far start 0.1 (3 cm) around the true depth and widen to the whole cube over this many steps."""
    w_quality: float = 1.0
    """Loss weight of the quality BCE."""
    w_rotation: float = 1.0
    """Loss weight of the rotation term (positives)."""
    w_width: float = 1.0
    """Loss weight of the width term (positives)."""
    w_depth: float = 1.0
    """Loss weight of the depth L1 (normalised units)."""
    target_ray_fraction: float = 0.5
    """Share of each sample's depth rays drawn from pixels that see the target bbox."""
    variance_lr_scale: float = 10.0
    """Learning-rate multiplier of NeuS's variance (inv_s = exp(10 variance)) so the surface can
    sharpen within a CPU-sized number of steps."""
    max_steps_per_epoch: int = 0
    """Cap on steps per epoch (0 = one pass over the training grasps)."""
    max_steps: int = 0
    """Stop after this many steps in total (0 = no limit)."""
    time_budget_h: float = 0.0
    """Stop (after validating and saving) when this many hours have passed (0 = no limit)."""
    threads: int = 0
    """torch CPU threads, set by ``acevis train`` for its process (0 = torch's default)."""
    seed: int = 0
    """Seed of sampling, augmentation and initialisation."""
    device: str = "cpu"
    """Torch device."""
    use_geo_ray: bool = True
    """Model ablation: C_ray and C_geo (False = centre feature only)."""
    use_nvs: bool = True
    """Model ablation: depth-synthesis branch and loss."""
    grasp_hidden: int = 128
    """Width of the grasp decoder MLP."""
    log_every: int = 20
    """Steps between progress-bar updates."""
    max_shards: int = 0
    """Use only the first N shards (0 = all)."""
    reload_data: bool = False
    """Reload the data directory before every epoch (train while ``acevis datagen`` still writes shards)."""
    init_from: str = ""
    """Start a new run from this checkpoint's weights (fine-tuning, e.g. the shipped model on new
    data): step 0, a fresh optimizer, no calibration; its architecture must match the flags above."""

    def __post_init__(self) -> None:
        from acevis.config import check_device, check_ranges

        check_ranges(self, TRAIN_RANGES)
        check_device(self.device, "TrainConfig.device")

    @property
    def batch_samples(self) -> int:
        return max(1, self.batch_size // self.grasps_per_sample)


RESUME_FIXED = ("val_fraction", "val_max_samples", "seed", "max_shards")
"""Options ``--resume`` must keep (the held-out split and the measured subset)."""


class Trainer:
    """Runs training; see the module docstring. ``run()`` returns the last validation metrics."""

    def __init__(self, data: str | Path, out: str | Path, cfg: TrainConfig, resume: bool = False,
                 show_progress: bool = True) -> None:
        self.cfg = cfg
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.data_dir = Path(data)
        torch.manual_seed(cfg.seed)
        self._load_data()
        self.show_progress = show_progress
        self.device = torch.device(cfg.device)
        mcfg = ModelConfig(use_geo_ray=cfg.use_geo_ray, use_nvs=cfg.use_nvs, grasp_hidden=cfg.grasp_hidden,
                           resolution=self.ds.resolution)
        self.epoch = 0
        self.step = 0
        self.elapsed = 0.0
        self.best_auc = -1.0
        self.history: list[dict[str, Any]] = []
        last = self.out / "last.pt"
        if resume and last.is_file():
            from acevis.train.resume import check_resume_config

            obj = load_checkpoint(last)
            check_resume_config(obj.get("meta", {}).get("train_config"), cfg, RESUME_FIXED, last, "train")
            self.model = model_from_checkpoint(obj, last).to(self.device)
            ex = obj.get("extra", {})
            self.opt = self._make_opt()
            self.sched = self._make_sched()
            if ex.get("scheduler") and self.sched is not None:
                try:
                    self.sched.load_state_dict(ex["scheduler"])
                except (KeyError, ValueError):
                    pass
            if "optimizer" in ex:
                try:
                    self.opt.load_state_dict(ex["optimizer"])
                except ValueError as e:  # parameter groups changed (e.g. a new per-group lr)
                    print(f"train: optimizer state of {last} not reused ({e}); Adam moments start afresh")
            self.epoch, self.step = int(ex.get("epoch", 0)), int(ex.get("step", 0))
            self.elapsed, self.best_auc = float(ex.get("elapsed", 0.0)), float(ex.get("best_auc", -1.0))
            if ex.get("builder_rng") is not None:
                self.builder.rng = np.random.default_rng()
                self.builder.rng.bit_generator.state = json.loads(ex["builder_rng"])
            old = obj.get("meta", {}).get("data_hash")
            if old and old != self.data_hash:
                print(f"train: resuming on changed data (was {old[:12]}..., now {self.data_hash[:12]}...)")
        else:
            self.model = (self._initial_weights(mcfg) if cfg.init_from else ACENBVModel(mcfg)).to(self.device)
            self.opt = self._make_opt()
            self.sched = self._make_sched()
        self.weights = LossWeights(cfg.w_quality, cfg.w_rotation, cfg.w_width, cfg.w_depth)

    def _initial_weights(self, mcfg: ModelConfig) -> ACENBVModel:
        """The model of ``cfg.init_from`` (raises ValueError naming the differing field when its
        architecture is not the one these options ask for), calibration dropped."""
        from acevis.core.model.calibration import QualityCalibration

        path = Path(self.cfg.init_from)
        model = model_from_checkpoint(load_checkpoint(path), path)
        mine, theirs = mcfg.to_dict(), model.cfg.to_dict()
        diff = {k: (theirs.get(k), v) for k, v in mine.items() if theirs.get(k) != v}
        if diff:
            raise ValueError(f"train: --init-from {path}: its model config differs from this run's {diff} (checkpoint, run)")
        model.calibration = QualityCalibration()
        return model

    def _make_sched(self) -> torch.optim.lr_scheduler.ReduceLROnPlateau | None:
        if self.cfg.lr_schedule == "constant":
            return None
        if self.cfg.lr_schedule != "plateau":
            raise ValueError(f"train: lr_schedule must be 'constant' or 'plateau', got {self.cfg.lr_schedule!r}")
        mins = [g["lr"] / 16 for g in self.opt.param_groups]
        return torch.optim.lr_scheduler.ReduceLROnPlateau(self.opt, mode="max", factor=0.5,
                                                          patience=self.cfg.lr_patience, min_lr=mins)

    def _load_data(self, rng_state: np.random.Generator | None = None) -> None:
        """(Re)load the shards; ``rng_state``: the training batch sampler's generator to keep (a reload)."""
        cfg = self.cfg
        self.ds = GraspDataset.load(self.data_dir, cfg.max_shards or None)
        self._shards = [p.name for p in shard_paths(self.data_dir)][: cfg.max_shards or None]
        self.data_hash = dataset_hash(self.data_dir)
        self.train_idx, self.val_idx = self.ds.split_by_scene(cfg.val_fraction, cfg.seed)
        if len(self.train_idx) == 0:
            raise ValueError(f"train: no training samples in {self.data_dir} (val_fraction={cfg.val_fraction} took them all)")
        self.builder = BatchBuilder(self.ds, cfg.grasps_per_sample, cfg.rays_per_sample, cfg.pos_fraction,
                                    cfg.augment, cfg.seed, cfg.target_ray_fraction)
        if rng_state is not None:
            self.builder.rng = rng_state
        self.val_builder = BatchBuilder(self.ds, cfg.grasps_per_sample, cfg.rays_per_sample, cfg.pos_fraction,
                                        False, cfg.seed + 1)

    def _make_opt(self) -> torch.optim.Optimizer:
        var = [p for n, p in self.model.named_parameters() if n == "variance"]
        rest = [p for n, p in self.model.named_parameters() if n != "variance"]
        groups: list[dict[str, Any]] = [{"params": rest}]
        if var:
            groups.append({"params": var, "lr": self.cfg.lr * self.cfg.variance_lr_scale, "weight_decay": 0.0})
        return torch.optim.Adam(groups, lr=self.cfg.lr, weight_decay=self.cfg.weight_decay)

    @property
    def steps_per_epoch(self) -> int:
        n_g = int(sum(self.ds.view_grasp_start[v + 1] - self.ds.view_grasp_start[v]
                      for v in self.ds.sample_view[self.train_idx]))
        steps = max(1, math.ceil(n_g / (self.cfg.batch_samples * self.cfg.grasps_per_sample)))
        return min(steps, self.cfg.max_steps_per_epoch) if self.cfg.max_steps_per_epoch else steps

    # -- one step -----------------------------------------------------------------------------------
    def _depth_range(self, b: Batch, tn: torch.Tensor, tf: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        steps = max(self.cfg.depth_curriculum_steps, 1)
        r = 0.1 + (2.0 - 0.1) * min(1.0, self.step / steps)
        return torch.maximum(tn, b.r_depth - r), torch.minimum(tf, b.r_depth + r)

    def losses(self, b: Batch, train: bool = True) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
        from acevis.core.model.render import ray_cube_intersect

        m = self.model
        planes = m.encode(b.grids)
        pred = m.predict_grasps(planes, b.g_centre, b.g_view)
        terms = grasp_losses(pred, b.g_label, b.g_angle, b.g_width, b.g_mask, m.cfg.w_max)
        outs: dict[str, Any] = {"grasp": pred}
        if m.cfg.use_nvs and bool(b.r_mask.any()):
            tn, tf, hit = ray_cube_intersect(b.r_o, b.r_d)
            near, far = self._depth_range(b, tn, tf) if train else (tn, tf)
            r = m.render(planes, b.r_o, b.r_d, near, far, training=True, perturb=train)
            terms["depth"] = depth_loss(r["depth"], b.r_depth, b.r_mask & hit)
            outs["render"] = r
        return terms, outs

    def train_step(self, samples: np.ndarray) -> dict[str, float]:
        self.model.train()
        b = self.builder.build(samples, train=True).to(self.device)
        terms, _ = self.losses(b, train=True)
        loss = total_loss(terms, self.weights)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 10.0)
        self.opt.step()
        self.step += 1
        return {"loss": loss.item(), **{k: v.item() for k, v in terms.items()}}

    # -- validation ---------------------------------------------------------------------------------
    @torch.no_grad()
    def validate(self) -> dict[str, Any]:
        idx = self.val_idx
        if len(idx) == 0:
            return {}
        if len(idx) > self.cfg.val_max_samples:
            idx = np.sort(np.random.default_rng(1234).choice(idx, self.cfg.val_max_samples, replace=False))
        return validation_metrics(self.model, self.ds, idx, self.cfg.batch_samples, self.cfg.val_rays, self.device)

    # -- loop ---------------------------------------------------------------------------------------
    def _meta(self, metrics: dict[str, Any]) -> dict[str, Any]:
        return {
            "data_hash": self.data_hash, "data_dir": str(self.data_dir), "data_summary": self.ds.summary(),
            "train_config": asdict(self.cfg), "epoch": self.epoch, "step": self.step,
            "train_hours": self.elapsed / 3600.0, "metrics": metrics, "git_commit": git_commit(),
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "datagen_meta": {k: v for k, v in self.ds.meta.items() if k != "intrinsics"},
            # the grasp-centre distribution the labels were drawn from = what inference should query
            "centre_sampling": "surface" if int(self.ds.meta.get("datagen_version", 1)) >= 2 else "uniform",
        }

    def _save(self, metrics: dict[str, Any]) -> None:
        extra = {"optimizer": self.opt.state_dict(), "epoch": self.epoch,
                 "scheduler": self.sched.state_dict() if self.sched is not None else None, "step": self.step, "elapsed": self.elapsed,
                 "best_auc": self.best_auc, "builder_rng": json.dumps(self.builder.rng.bit_generator.state)}
        save_checkpoint(self.out / "last.pt", self.model, self._meta(metrics), extra=extra)
        auc = metrics.get("auc", float("nan"))
        if not (isinstance(auc, float) and math.isnan(auc)) and auc > self.best_auc or not (self.out / "best.pt").exists():
            self.best_auc = max(self.best_auc, auc if auc == auc else -1.0)
            save_checkpoint(self.out / "best.pt", self.model, self._meta(metrics))

    def run(self) -> dict[str, Any]:
        from tqdm import tqdm

        cfg = self.cfg
        (self.out / "train_config.json").write_text(json.dumps(asdict(cfg), indent=2))
        metrics: dict[str, Any] = {}
        t_start = time.perf_counter() - self.elapsed
        stop = False
        if (cfg.max_steps and self.step >= cfg.max_steps) or (cfg.time_budget_h and self.elapsed > cfg.time_budget_h * 3600):
            stop = True  # a resumed run that already spent its budget: nothing to do (reruns are no-ops)
            if self.show_progress:
                print(f"train: {self.out} is done (step {self.step}, {self.elapsed / 3600:.2f} h): nothing to train")
        while self.epoch < cfg.epochs and not stop:
            if cfg.reload_data and [p.name for p in shard_paths(self.data_dir)][: cfg.max_shards or None] != self._shards:
                self._load_data(self.builder.rng)
                if self.show_progress:
                    print(f"train: reloaded {self.data_dir}: {self.ds.summary()}")
            spe = self.steps_per_epoch
            order = self.builder.rng.permutation(np.resize(self.builder.rng.permutation(self.train_idx),
                                                           spe * cfg.batch_samples))
            bar = tqdm(range(spe), desc=f"epoch {self.epoch + 1}/{cfg.epochs}", disable=not self.show_progress,
                       dynamic_ncols=True, mininterval=5.0)
            run: dict[str, float] = {}
            for s in bar:
                logs = self.train_step(order[s * cfg.batch_samples : (s + 1) * cfg.batch_samples])
                for k, v in logs.items():
                    run[k] = 0.9 * run.get(k, v) + 0.1 * v
                if s % cfg.log_every == 0:
                    bar.set_postfix({k: f"{v:.3f}" for k, v in run.items()})
                self.elapsed = time.perf_counter() - t_start
                if (cfg.max_steps and self.step >= cfg.max_steps) or (
                        cfg.time_budget_h and self.elapsed > cfg.time_budget_h * 3600):
                    stop = True
                    break
            bar.close()
            self.epoch += 1
            metrics = self.validate()
            metrics.update({"epoch": self.epoch, "step": self.step, "hours": self.elapsed / 3600,
                            "train": {k: round(v, 5) for k, v in run.items()}})
            if self.sched is not None and isinstance(metrics.get("auc"), float) and metrics["auc"] == metrics["auc"]:
                self.sched.step(metrics["auc"])
            metrics["lr"] = self.opt.param_groups[0]["lr"]
            self.history.append(metrics)
            with open(self.out / "metrics.jsonl", "a") as f:
                f.write(json.dumps(metrics) + "\n")
            self._save(metrics)
            if self.show_progress:
                print(f"epoch {self.epoch}: " + ", ".join(
                    f"{k}={metrics[k]:.3f}" for k in ("auc", "accuracy", "precision", "recall", "precision_at_0.9", "top1",
                                                       "depth_l1_unseen_target_m") if isinstance(metrics.get(k), float)))
        return metrics
