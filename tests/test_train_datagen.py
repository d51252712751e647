"""acevis datagen on a tiny scene (SAPIEN physics, open3d depth), its label-preserving geometric
rejection, and a 2-step training smoke test on the data it wrote."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from acevis.train.labeller import strided_intrinsics, widest_run_order


def test_widest_run_order():
    f = np.array([True, True, False, True, True, True])  # runs (circular): [3, 4, 5, 0, 1]
    assert widest_run_order(f, 2) == [5]
    f = np.array([True, False, True, True, False, False])
    assert widest_run_order(f, 2) == [3, 0]
    assert widest_run_order(np.zeros(6, bool), 2) == []
    assert widest_run_order(np.ones(6, bool), 2) == [0, 3]


def _hull(path: Path):
    from scipy.spatial import ConvexHull

    v = np.array([[float(x) for x in line.split()[1:4]] for line in path.read_text().splitlines() if line.startswith("v ")])
    return ConvexHull(v)


@pytest.mark.sim
def test_rejection_boxes_lie_inside_the_panda_collision_hulls():
    """The shrunk test boxes must sit inside the hand's and fingers' convex collision shapes, or a
    'certain collision' could be a miss."""
    from acevis.sim.hand import FINGER_JOINT_Z, SIM_GRIPPER
    from acevis.train.geometric import RejectionBoxes

    meshes = Path(__import__("acevis.sim", fromlist=["x"]).__file__).parent / "assets" / "panda" / "meshes"
    boxes = RejectionBoxes.for_gripper(SIM_GRIPPER, pregrasp=0.0)
    hg = SIM_GRIPPER.hand_to_grasp

    def corners(lo, hi):
        return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])

    hand = _hull(meshes / "hand.obj")
    c = corners(*boxes.palm) + [0, 0, hg]  # grasp frame -> panda_hand frame
    assert np.all(hand.equations[:, :3] @ c.T + hand.equations[:, 3:4] <= 0), "palm box leaves hand.obj's hull"
    finger = _hull(meshes / "finger.obj")
    lo, hi = boxes.fingers[0]  # left finger, open to 8 cm: its link sits at y = +0.04, z = FINGER_JOINT_Z
    c = corners(lo, hi) + [0, -SIM_GRIPPER.max_width / 2, hg - FINGER_JOINT_Z]
    assert np.all(finger.equations[:, :3] @ c.T + finger.equations[:, 3:4] <= 0), "finger box leaves finger.obj's hull"


def _reject_view_brute_force(centres, view, angles, obstacles, target, boxes):
    """Every surface point tested in every grasp frame (no pre-filtering): the reference."""
    from acevis.core.grasp import rotation_from_view_angle

    R = rotation_from_view_angle(np.broadcast_to(view, (len(angles), 3)), angles)  # (A, 3, 3) grasp -> world

    def inside(pts, lo, hi):  # (C, A) any point of pts inside the box in the grasp frame
        q = np.einsum("aji,cnj->cani", R, pts[None] - centres[:, None])  # R^T (p - c): (C, A, N, 3)
        return ((q >= lo) & (q <= hi)).all(-1).any(-1)

    coll = np.zeros((len(centres), len(angles)), bool)
    for lo, hi in (*boxes.fingers, boxes.palm):
        coll |= inside(obstacles, lo, hi)
    return coll, ~inside(target, *boxes.closing)


def test_reject_view_matches_testing_every_point_in_every_grasp_frame():
    """The pre-filters of reject_view (z slab, cylinder, per-box ring, early stop) drop no point
    that a full test would find: same collisions and empties on random clutter, far from the
    table so that only the boxes decide."""
    from acevis.sim.hand import SIM_GRIPPER
    from acevis.train.geometric import RejectionBoxes, reject_view

    rng = np.random.default_rng(3)
    boxes = RejectionBoxes.for_gripper(SIM_GRIPPER, 0.05)
    blobs = rng.uniform([-0.1, -0.1, 0.5], [0.1, 0.1, 0.6], (12, 3))
    obstacles = (blobs[:, None] + rng.normal(0, 0.02, (12, 300, 3))).reshape(-1, 3)
    target = obstacles[:300]
    n_coll = n_empty = 0
    for _ in range(4):
        view = rng.normal(size=3)
        view = view / np.linalg.norm(view)
        centres = rng.uniform([-0.1, -0.1, 0.5], [0.1, 0.1, 0.6], (40, 3))
        centres[:8] = target[rng.choice(300, 8)] + rng.normal(0, 0.005, (8, 3))
        angles = rng.uniform(0, np.pi / 6) + np.arange(6) * np.pi / 6
        coll, empty = reject_view(centres, view, angles, obstacles, target, boxes, table_z=-1.0)
        ref_coll, ref_empty = _reject_view_brute_force(centres, view, angles, obstacles, target, boxes)
        np.testing.assert_array_equal(coll, ref_coll)
        np.testing.assert_array_equal(empty, ref_empty)
        n_coll, n_empty = n_coll + coll.sum(), n_empty + (~empty).sum()
    assert 0 < n_coll < 4 * 40 * 6 and 0 < n_empty < 4 * 40 * 6  # both outcomes occur


def tiny_config(**kw):
    from acevis.train.datagen import DatagenConfig

    base = dict(scenes=1, seed=7, scenes_per_shard=1, targets_per_scene=1, grasp_views=2, extra_observations=1,
                centres_per_view=12, multi_tsdfs=1, side_pairs=1, renderer="raycast", width=80, height=60, target_stride=2)
    base.update(kw)
    return DatagenConfig(**base)


@pytest.mark.sim
@pytest.mark.slow
def test_datagen_then_train_two_steps(tmp_path):
    from acevis.core.model import load_model
    from acevis.train.datagen import run_datagen
    from acevis.train.dataset import GraspDataset
    from acevis.train.trainer import TrainConfig, Trainer

    out = tmp_path / "data"
    tot = run_datagen(tiny_config(), out, workers=1, show_progress=False)
    assert tot["labels"] == 24 and tot["shards_written"] == 1
    assert tot["labels_per_s"] > 0
    man = json.loads((out / "manifest.json").read_text())
    assert man["shards"][0]["file"] == "shard_00000.npz" and len(man["shards"][0]["sha256"]) == 64
    assert man["shards"][0]["bytes"] == (out / "shard_00000.npz").stat().st_size
    ds = GraspDataset.load(out)
    s = ds.summary()
    # 2 grasp views + 1 observation-only view, each a single-view TSDF, plus one fused TSDF
    assert s["views"] == 2 and s["tsdfs"] == 4
    assert s["front-observe-front-grasp"] == 2 and s["front-observe-side-grasp"] == 2
    assert s["multi-observe-front-grasp"] + s["multi-observe-side-grasp"] >= 1
    # the observation-only TSDF fused no labelled view; the grasp views' own TSDFs fused themselves
    assert (ds.tsdf_views[:2, 0] == [0, 1]).all() and (ds.tsdf_views[2] == -1).all()
    # synthesis targets: every 2nd pixel of the 80x60 render, with the matching camera
    assert ds.view_depth.shape == (2, 30, 40) and (ds.view_depth > 0).mean() > 0.9
    assert ds.intrinsics == strided_intrinsics(ds.intrinsics.__class__.from_dict(ds.meta["observation_intrinsics"]), 2)
    assert ds.tsdf_grid.dtype == np.uint8 and ds.meta["datagen_version"] == 2
    # physics-labelled grasps carry source 0; every positive came from a trial
    assert set(np.unique(ds.grasp_source)) <= {0, 1}
    assert np.all(ds.grasp_source[ds.grasp_label > 0] == 0)
    # resumable: a second run finds the shard and writes nothing
    again = run_datagen(tiny_config(), out, workers=1, show_progress=False)
    assert again["shards_written"] == 0 and again["shards_skipped"] == 1
    with pytest.raises(ValueError, match="other settings"):
        run_datagen(tiny_config(centres_per_view=5), out, workers=1, show_progress=False)

    cfg = TrainConfig(epochs=1, max_steps_per_epoch=2, batch_size=32, grasps_per_sample=8, rays_per_sample=32,
                      val_fraction=0.0, threads=1)
    tr = Trainer(out, tmp_path / "run", cfg, show_progress=False)
    m0 = {k: v.detach().clone() for k, v in tr.model.state_dict().items()}
    tr.run()
    assert tr.step == 2
    m = load_model(tmp_path / "run" / "last.pt")
    changed = [k for k, v in m.state_dict().items() if not np.allclose(v.numpy(), m0[k].numpy())]
    assert any(k.startswith("encoder") for k in changed) and any(k.startswith("grasp_decoder") for k in changed)
    assert m.checkpoint_meta["data_hash"] == tr.data_hash


@pytest.mark.sim
@pytest.mark.slow
def test_datagen_and_train_commands(tmp_path, capsys):
    """``acevis datagen`` then ``acevis train --export`` end to end through the CLI."""
    from acevis.cli import main
    from acevis.core.model import load_model
    from acevis.train.dataset import PAIR_TYPES

    data, run, exp = tmp_path / "d", tmp_path / "r", tmp_path / "w" / "m.pt"
    rc = main(["datagen", "--out", str(data), "--scenes", "1", "--seed", "11", "--scenes-per-shard", "1",
               "--targets-per-scene", "1", "--grasp-views", "2", "--extra-observations", "1", "--centres-per-view", "6",
               "--multi-tsdfs", "1", "--renderer", "raycast", "--width", "64", "--height", "48", "--target-stride", "2",
               "--workers", "0", "--quiet"])
    assert rc == 0 and "labels/s" in capsys.readouterr().out
    rc = main(["train", "--data", str(data), "--out", str(run), "--epochs", "1", "--max-steps-per-epoch", "2",
               "--batch-size", "16", "--grasps-per-sample", "8", "--rays-per-sample", "16", "--val-fraction", "0",
               "--threads", "1", "--quiet", "--export", str(exp)])
    assert rc == 0
    assert load_model(exp).checkpoint_meta["step"] == 2
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    assert [r["step"] for r in rows] == [2]
    from PIL import Image  # the curves of what was measured, as a picture beside the checkpoints

    with Image.open(run / "training_curves.png") as im:
        assert im.format == "PNG" and im.size[0] > 1000 and im.size[1] > 200
    # held-out metrics of a checkpoint (every scene held out here), top-1 success per pair type included
    rc = main(["train", "--data", str(data), "--out", str(tmp_path / "e"), "--evaluate", str(exp), "--val-fraction", "1",
               "--max-shards", "1", "--val-rays", "8"])
    assert rc == 0 and "top-1 success by pair type" in capsys.readouterr().out
    ev = json.loads((tmp_path / "e" / "eval.json").read_text())
    assert ev["top1_groups"] == ev["val_samples"] > 0 and 0.0 <= ev["top1"] <= ev["top1_oracle"] <= 1.0
    assert ev["max_shards"] == 1 and set(ev["by_type"]) <= set(PAIR_TYPES)


def test_strided_intrinsics_is_exact():
    from acevis.core.geometry import CameraIntrinsics

    big = CameraIntrinsics.from_fov(640, 480, 42.5)
    small = strided_intrinsics(big, 4)
    assert (small.width, small.height) == (160, 120)
    # pixel (u', v') of depth[::4, ::4] is pixel (4u', 4v'): the same ray
    np.testing.assert_allclose(small.pixel_rays(), big.pixel_rays()[::4, ::4], atol=1e-12)


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.ray
def test_datagen_on_ray_writes_the_same_shard(tmp_path):
    """``--ray`` runs the shards through the executors of ``acevis eval --ray``; a shard is a pure
    function of the config and its seeds, so a local Ray instance writes the same bytes."""
    from acevis.train.datagen import run_datagen

    cfg = tiny_config(centres_per_view=6, extra_observations=0)
    a = run_datagen(cfg, tmp_path / "inline", workers=0, show_progress=False)
    b = run_datagen(cfg, tmp_path / "ray", workers=1, show_progress=False, ray="local")
    assert a["labels"] == b["labels"] == 12
    ma = json.loads((tmp_path / "inline" / "manifest.json").read_text())["shards"][0]
    mb = json.loads((tmp_path / "ray" / "manifest.json").read_text())["shards"][0]
    assert ma["sha256"] == mb["sha256"] and mb["pid"] != ma["pid"]


def test_train_smoke_on_synthetic_data(tmp_path):
    """Training, validation metrics, checkpoints and resume on the analytic stand-in data (no simulator)."""
    from acevis.train.dataset import write_shard
    from acevis.train.synthetic import synthetic_shard
    from acevis.train.trainer import TrainConfig, Trainer

    a, meta = synthetic_shard(list(range(6)))
    write_shard(tmp_path / "d" / "shard_00000.npz", a, meta)
    cfg = TrainConfig(epochs=1, max_steps_per_epoch=2, batch_size=32, grasps_per_sample=8, rays_per_sample=32,
                      val_fraction=0.34, val_rays=32, threads=1)
    tr = Trainer(tmp_path / "d", tmp_path / "r", cfg, show_progress=False)
    assert len(tr.val_idx) > 0
    met = tr.run()
    for k in ("auc", "accuracy", "precision_at_0.9", "depth_l1_unseen_target_m", "by_type"):
        assert k in met
    assert np.isfinite(met["depth_l1_unseen_target_m"]) and met["depth_l1_unseen_target_m"] > 0
    assert met["top1_groups"] == met["val_samples"] and 0.0 <= met["top1"] <= met["top1_oracle"] <= 1.0
    assert sum(v["top1_groups"] for v in met["by_type"].values()) == met["top1_groups"]
    lines = (tmp_path / "r" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 1 and json.loads(lines[0])["step"] == 2
    tr2 = Trainer(tmp_path / "d", tmp_path / "r", TrainConfig(**{**cfg.__dict__, "epochs": 2}), resume=True, show_progress=False)
    assert (tr2.epoch, tr2.step) == (1, 2)
    tr2.run()
    assert tr2.step == 4 and len((tmp_path / "r" / "metrics.jsonl").read_text().splitlines()) == 2
    from acevis.train.resume import ResumeConfigError

    with pytest.raises(ResumeConfigError, match=r"val_fraction = 0\.5, but the run in .* used 0\.\d+.*--val-fraction"):
        Trainer(tmp_path / "d", tmp_path / "r", TrainConfig(**{**cfg.__dict__, "epochs": 3, "val_fraction": 0.5}),
                resume=True, show_progress=False)


def test_reload_data_picks_up_new_shards_and_keeps_the_sampling_stream(tmp_path):
    """``--reload-data``: a shard written while training runs joins at the next epoch (more
    samples, same split of the old scenes), and the batch sampler keeps its generator."""
    from acevis.train.dataset import write_shard
    from acevis.train.synthetic import synthetic_shard
    from acevis.train.trainer import TrainConfig, Trainer

    a, meta = synthetic_shard(list(range(6)))
    write_shard(tmp_path / "d" / "shard_00000.npz", a, meta)
    cfg = TrainConfig(epochs=1, max_steps_per_epoch=1, batch_size=16, grasps_per_sample=8, rays_per_sample=16,
                      val_fraction=0.34, val_rays=16, threads=1, reload_data=True)
    tr = Trainer(tmp_path / "d", tmp_path / "r", cfg, show_progress=False)
    def val_seeds(t):
        return set(t.ds.scene_seed[t.ds.sample_scene()[t.val_idx]].tolist())

    n0, val0 = tr.ds.n_samples, val_seeds(tr)
    tr.run()
    rng = tr.builder.rng
    b, meta_b = synthetic_shard(list(range(6, 12)))
    write_shard(tmp_path / "d" / "shard_00001.npz", b, meta_b)
    tr.cfg = TrainConfig(**{**cfg.__dict__, "epochs": 2})
    tr.run()
    assert tr.step == 2 and tr._shards == ["shard_00000.npz", "shard_00001.npz"]
    assert tr.ds.n_samples > n0
    assert tr.builder.rng is rng
    assert val0 and val0 <= val_seeds(tr)


def test_init_from_starts_a_new_run_from_a_checkpoints_weights(tmp_path):
    """``--init-from``: a fresh run (step 0) whose weights are the checkpoint's, without its
    calibration; a checkpoint of another architecture is refused naming the field."""
    import torch

    from acevis.core.model.calibration import QualityCalibration
    from acevis.core.model.checkpoint import load_checkpoint
    from acevis.train.dataset import write_shard
    from acevis.train.synthetic import synthetic_shard
    from acevis.train.trainer import TrainConfig, Trainer

    a, meta = synthetic_shard(list(range(6)))
    write_shard(tmp_path / "d" / "shard_00000.npz", a, meta)
    cfg = TrainConfig(epochs=1, max_steps_per_epoch=2, batch_size=16, grasps_per_sample=8, rays_per_sample=16,
                      val_fraction=0.34, val_rays=16, threads=1)
    Trainer(tmp_path / "d", tmp_path / "a", cfg, show_progress=False).run()
    src = load_checkpoint(tmp_path / "a" / "last.pt")
    fresh = Trainer(tmp_path / "d", tmp_path / "fresh", cfg, show_progress=False)
    ft = Trainer(tmp_path / "d", tmp_path / "b", TrainConfig(**{**cfg.__dict__, "init_from": str(tmp_path / "a" / "last.pt")}),
                 show_progress=False)
    assert ft.step == 0 and ft.epoch == 0
    sd = ft.model.state_dict()
    assert all(torch.equal(sd[k], src["state_dict"][k]) for k in sd)
    assert not all(torch.equal(sd[k], fresh.model.state_dict()[k]) for k in sd)
    assert ft.model.calibration == QualityCalibration()
    with pytest.raises(ValueError, match="use_nvs"):
        Trainer(tmp_path / "d", tmp_path / "c", TrainConfig(**{**cfg.__dict__, "use_nvs": False,
                                                               "init_from": str(tmp_path / "a" / "last.pt")}),
                show_progress=False)


def test_a_resumed_run_that_reached_max_steps_trains_no_further(tmp_path):
    """Rerunning a finished `acevis train --resume --max-steps N` (a pipeline's rerun) changes nothing."""
    from acevis.train.dataset import write_shard
    from acevis.train.synthetic import synthetic_shard
    from acevis.train.trainer import TrainConfig, Trainer

    a, meta = synthetic_shard(list(range(6)))
    write_shard(tmp_path / "d" / "shard_00000.npz", a, meta)
    cfg = TrainConfig(epochs=100, max_steps=3, max_steps_per_epoch=2, batch_size=16, grasps_per_sample=8,
                      rays_per_sample=16, val_fraction=0.34, val_rays=16, threads=1)
    Trainer(tmp_path / "d", tmp_path / "r", cfg, show_progress=False).run()
    before = {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()}
    tr = Trainer(tmp_path / "d", tmp_path / "r", cfg, resume=True, show_progress=False)
    assert tr.step == 3
    tr.run()
    assert tr.step == 3 and {p.name: p.read_bytes() for p in (tmp_path / "r").iterdir()} == before


def test_the_datagen_bench_steady_rate_leaves_each_workers_first_shard_out():
    from acevis.bench.datagen import steady_labels_per_s

    shards = [  # worker 1: a slow first shard (shader compile), then 2 at 100 labels / 2 s; worker 2: 1 then 1
        {"shard": 0, "pid": 1, "labels": 100, "seconds": 12.0},
        {"shard": 2, "pid": 1, "labels": 100, "seconds": 2.0},
        {"shard": 3, "pid": 1, "labels": 100, "seconds": 2.0},
        {"shard": 1, "pid": 2, "labels": 100, "seconds": 11.0},
        {"shard": 4, "pid": 2, "labels": 200, "seconds": 6.0},
    ]
    rate, n = steady_labels_per_s(shards, workers=2)
    assert n == 3
    assert abs(rate - 400 / 10.0 * 2) < 1e-9  # (100 + 100 + 200) labels over 2 + 2 + 6 s, times 2 workers
    only_first, n1 = steady_labels_per_s([{"shard": 0, "pid": 7, "labels": 50, "seconds": 5.0}], workers=1)
    assert (only_first, n1) == (10.0, 1)  # a worker with one shard: that shard counts
