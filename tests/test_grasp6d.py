"""The 6-DoF grasp network of the baselines: rotation output, GIGA's loss, checkpoints (a digest over
weights and calibration), the VGN-style selection on a TSDF, and training on synthetic shards."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from acevis.core.grasp import flip_half_turn, rotation_from_view_angle
from acevis.core.grasp6d.checkpoint import CheckpointError, load_grasp6d, save_grasp6d
from acevis.core.grasp6d.detector import Grasp6DDetector, Grasp6DDetectorConfig, smooth3d
from acevis.core.grasp6d.network import Grasp6DConfig, Grasp6DNet, grasp6d_losses, orthonormal_axes
from acevis.core.model.calibration import QualityCalibration

SMALL = Grasp6DConfig(feat_dim=8, unet_depth=2, unet_base=8, hidden=32, blocks=1)

finite = st.floats(-10, 10, allow_nan=False, width=32)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float32, (5, 6), elements=finite))
def test_orthonormal_axes_are_rotations_along_the_approach(raw):
    a, y = raw[:, :3], raw[:, 3:]
    cross = np.linalg.norm(np.cross(a, y), axis=1)
    ok = (np.linalg.norm(a, axis=1) > 1e-2) & (cross > 1e-2 * np.linalg.norm(a, axis=1) * np.linalg.norm(y, axis=1) + 1e-3)
    if not ok.any():
        return
    R = orthonormal_axes(torch.from_numpy(raw[ok])).double().numpy()
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-4)
    assert np.allclose(np.linalg.det(R), 1.0, atol=1e-4)
    z = a[ok] / np.linalg.norm(a[ok], axis=1, keepdims=True)
    assert np.allclose(R[:, :, 2], z, atol=1e-4)


def test_rotation_loss_is_zero_at_the_label_and_half_turn_symmetric():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(1, 4, 3))
    R = rotation_from_view_angle(v, rng.uniform(-np.pi, np.pi, (1, 4)))
    raw = torch.from_numpy(np.concatenate([R[..., :, 2], R[..., :, 1]], -1))
    out = {"q_logit": torch.zeros(1, 4, dtype=torch.float64), "rotation": orthonormal_axes(raw),
           "width": torch.full((1, 4), 0.04, dtype=torch.float64)}
    lab, mask, w = torch.ones(1, 4), torch.ones(1, 4, dtype=torch.bool), torch.full((1, 4), 0.04)
    same = grasp6d_losses(out, lab, torch.from_numpy(R), w, mask)
    flipped = grasp6d_losses(out, lab, torch.from_numpy(flip_half_turn(R)), w, mask)
    assert float(same["rotation"]) == pytest.approx(0.0, abs=1e-9)
    assert float(flipped["rotation"]) == pytest.approx(0.0, abs=1e-9)
    assert float(same["width"]) == pytest.approx(0.0, abs=1e-12)
    # a wrong approach costs; negatives never pay rotation or width
    other = grasp6d_losses(out, lab, torch.from_numpy(rotation_from_view_angle(-v, np.zeros((1, 4)))), w, mask)
    assert float(other["rotation"]) > 1.0
    neg = grasp6d_losses(out, torch.zeros(1, 4), torch.from_numpy(rotation_from_view_angle(-v, np.zeros((1, 4)))), w, mask)
    assert float(neg["rotation"]) == 0.0 and float(neg["quality"]) == pytest.approx(np.log(2), rel=1e-6)


@settings(max_examples=10, deadline=None)
@given(st.floats(0.3, 2.5), st.integers(0, 10_000))
def test_smooth3d_matches_scipy_nearest(sigma, seed):
    from scipy.ndimage import gaussian_filter

    vol = np.random.default_rng(seed).random((7, 9, 11)).astype(np.float32)
    ours = smooth3d(torch.from_numpy(vol), sigma).numpy()
    ref = gaussian_filter(vol.astype(np.float64), sigma, mode="nearest", truncate=np.ceil(2.5 * sigma) / sigma)
    assert np.allclose(ours, ref, atol=1e-5)


def test_checkpoint_round_trip_and_a_flipped_calibration_is_refused(tmp_path):
    net = Grasp6DNet(SMALL)
    net.calibration = QualityCalibration(method="platt", a=1.448, b=-0.3)
    path = tmp_path / "g.pt"
    save_grasp6d(path, net, {"note": "test"})
    back = load_grasp6d(path)
    assert back.calibration.a == pytest.approx(1.448) and back.checkpoint_meta["note"] == "test"
    g = torch.rand(1, 1, 40, 40, 40)
    p = torch.rand(1, 5, 3) - 0.5
    net.eval()
    assert torch.allclose(net(g, p)["quality"], back(g, p)["quality"])
    # halve the Platt slope inside the file (no sidecar check: rewrite it too) -> the content digest says so
    obj = torch.load(path, weights_only=True)
    obj["calibration"]["a"] = 0.724
    torch.save(obj, path)
    path.with_name("g.pt.sha256").unlink()
    with pytest.raises(CheckpointError, match="content hash"):
        load_grasp6d(path)


def test_a_file_replaced_behind_its_sidecar_is_named(tmp_path):
    path = tmp_path / "g.pt"
    save_grasp6d(path, Grasp6DNet(SMALL))
    path.write_bytes(path.read_bytes()[:-10] + b"0123456789")
    with pytest.raises(CheckpointError, match=r"g\.pt.*SHA-256"):
        load_grasp6d(path)


@pytest.fixture(scope="module")
def box_volume():
    from box_scene import BoxScene

    scene = BoxScene(neighbours=[((0.04, 0.04, 0.12), (0.5, 0.07))])
    return scene, scene.volume(scene.all_round_views())


class PeakNet(Grasp6DNet):
    """The real network with its quality replaced by a known field: two bumps (normalised task
    coordinates), top-down rotations; the selection must find exactly the bumps' voxels."""

    def __init__(self, peaks):
        super().__init__(SMALL)
        self.peaks = torch.as_tensor(np.asarray(peaks), dtype=torch.float32)

    def predict(self, planes, points):
        out = super().predict(planes, points)
        d2 = ((points[:, :, None, :] - self.peaks[None, None]) ** 2).sum(-1)  # (B, N, P)
        q = torch.logsumexp(-d2 / (2 * 0.03**2), -1) * 1.0
        down = torch.tensor([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
        return dict(out, q_logit=q - 0.5, rotation=down.expand(*points.shape[:2], 3, 3))


def test_detector_finds_the_maxima_of_a_known_quality_field(box_volume):
    scene, vol = box_volume
    size, R = vol.size, vol.resolution
    inside = (np.array(scene.bbox.center) - vol.T_world_task[:3, 3]) / size - 0.5
    outside = inside + np.array([0.0, 0.2, 0.0])  # 6 cm off the box: free space, outside the query region
    det = Grasp6DDetector(PeakNet([inside, outside]), cfg=Grasp6DDetectorConfig(min_quality=0.0))
    gs = det.detect(vol, scene.bbox, None, torch.Generator())
    assert len(gs) == 1
    vox = np.floor((inside + 0.5) * R)
    expect = (vox + 0.5) * vol.voxel_size + vol.T_world_task[:3, 3]
    assert np.abs(gs.centers[0] - expect).max() <= vol.voxel_size + 1e-9
    assert gs.rotations[0][2, 2] == pytest.approx(-1.0)


def test_detector_selects_local_maxima_with_the_tip_in_the_bbox(box_volume):
    scene, vol = box_volume
    lo_n = (np.array(scene.bbox.lo) - vol.T_world_task[:3, 3]) / vol.size - 0.5
    hi_n = (np.array(scene.bbox.hi) - vol.T_world_task[:3, 3]) / vol.size - 0.5
    # two bumps inside the box, one in the query margin beside it (its tip is outside the bbox)
    peaks = np.array([lo_n + 0.25 * (hi_n - lo_n), lo_n + 0.75 * (hi_n - lo_n),
                      [hi_n[0] + 0.035, 0.5 * (lo_n[1] + hi_n[1]), 0.5 * (lo_n[2] + hi_n[2])]])
    det = Grasp6DDetector(PeakNet(peaks), cfg=Grasp6DDetectorConfig(min_quality=0.0))
    gs = det.detect(vol, scene.bbox, None, torch.Generator())
    assert len(gs) == 2
    assert np.all(np.diff(gs.qualities) <= 1e-12)  # best first
    tips = gs.centers + det.cfg.tip_offset * gs.rotations[:, :, 2]
    assert np.all((tips >= scene.bbox.lo - 1e-9) & (tips <= scene.bbox.hi + 1e-9))
    R = gs.rotations
    assert np.allclose(R.transpose(0, 2, 1) @ R, np.eye(3), atol=1e-5)
    # every centre is a voxel centre of the TSDF grid, none in observed free space
    idx = (gs.centers - vol.T_world_task[:3, 3]) / vol.voxel_size - 0.5
    assert np.allclose(idx, np.round(idx), atol=1e-6)
    ii = np.round(idx).astype(int)
    t = vol.tsdf.numpy()[ii[:, 0], ii[:, 1], ii[:, 2]]
    w = vol.weight.numpy()[ii[:, 0], ii[:, 1], ii[:, 2]]
    assert not np.any((w > 0) & (t > det.cfg.free_tsdf))
    # each kept grasp is a maximum of the smoothed quality over its 3x3x3 neighbourhood
    p = det.predict_region(vol, scene.bbox)
    q = smooth3d(torch.sigmoid(p["q_logit"]), det.cfg.smooth_sigma).numpy()
    lo, _ = det.query_region(vol, scene.bbox)
    for k in ii[:20] - lo:
        nb = q[max(k[0] - 1, 0): k[0] + 2, max(k[1] - 1, 0): k[1] + 2, max(k[2] - 1, 0): k[2] + 2]
        assert q[tuple(k)] >= nb.max() - 1e-7
    # the query region covers the bbox grown by the margin, no more than one voxel beyond
    lo, hi = det.query_region(vol, scene.bbox)
    c_lo = (lo + 0.5) * vol.voxel_size + vol.T_world_task[:3, 3]
    c_hi = (hi + 0.5) * vol.voxel_size + vol.T_world_task[:3, 3]
    m = det.cfg.bbox_margin
    assert np.all(c_lo <= scene.bbox.lo - m + vol.voxel_size) and np.all(c_lo >= scene.bbox.lo - m - vol.voxel_size)
    assert np.all(c_hi >= scene.bbox.hi + m - vol.voxel_size) and np.all(c_hi <= scene.bbox.hi + m + vol.voxel_size)


def test_detector_puts_no_centre_in_front_of_an_observed_surface(box_volume):
    """A quality peak at the box's top face, just in front of it (observed, 0 < tsdf < 0.5: the band VGN keeps
    for its palm-origin frame) is no grasp centre of ours, whose centre sits between the pads: it
    would close on air. Allowed only when the mask is widened to that band."""
    scene, vol = box_volume
    v = vol.voxel_size
    top = np.array([*scene.bbox.center[:2], scene.bbox.hi[2]])
    ijk = np.floor((top - vol.T_world_task[:3, 3]) / v).astype(int)
    t, w = vol.tsdf.numpy(), vol.weight.numpy()
    above = next(ijk + [0, 0, k] for k in range(0, 4) if w[tuple(ijk + [0, 0, k])] > 0 and 0 < t[tuple(ijk + [0, 0, k])] < 0.5)
    peak = (above + 0.5) / vol.resolution - 0.5
    strict = Grasp6DDetector(PeakNet([peak]), cfg=Grasp6DDetectorConfig(min_quality=0.0))
    wide = Grasp6DDetector(PeakNet([peak]), cfg=Grasp6DDetectorConfig(min_quality=0.0, free_tsdf=0.5))
    centre = (above + 0.5) * v + vol.T_world_task[:3, 3]
    for det, kept in ((wide, True), (strict, False)):
        gs = det.detect(vol, scene.bbox, None, torch.Generator())
        at_peak = np.linalg.norm(gs.centers - centre, axis=1) < 1e-6 if len(gs) else np.zeros(0, bool)
        assert bool(at_peak.any()) is kept, det.cfg.free_tsdf
        ii = np.round((gs.centers - vol.T_world_task[:3, 3]) / v - 0.5).astype(int)
        assert not np.any((w[tuple(ii.T)] > 0) & (t[tuple(ii.T)] > det.cfg.free_tsdf))


def test_detector_ignores_the_camera(box_volume):
    scene, vol = box_volume
    torch.manual_seed(1)
    det = Grasp6DDetector(Grasp6DNet(SMALL))
    a = det.detect(vol, scene.bbox, np.array([0.0, 0.0, -1.0]), torch.Generator())
    b = det.detect(vol, scene.bbox, np.array([0.7, 0.0, -0.7]), torch.Generator())
    assert np.array_equal(a.centers, b.centers) and np.array_equal(a.qualities, b.qualities)


def test_training_on_synthetic_shards_learns_and_resumes(tmp_path):
    from acevis.train.dataset import write_shard
    from acevis.train.grasp6d import Grasp6DTrainConfig, Grasp6DTrainer
    from acevis.train.synthetic import synthetic_shard

    data = tmp_path / "data"
    data.mkdir()
    for i, seeds in enumerate((list(range(0, 12)), list(range(12, 24)))):
        a, m = synthetic_shard(seeds)
        write_shard(data / f"shard_{i:05d}.npz", a, m)
    cfg = Grasp6DTrainConfig(epochs=1, batch_tsdfs=4, grasps_per_tsdf=16, hidden=32, blocks=1, feat_dim=8, unet_base=8, val_fraction=0.25,
                             lr=3e-3, seed=3)
    tr = Grasp6DTrainer(data, tmp_path / "run", cfg, show_progress=False)
    assert len(set(tr.data.train_tsdfs) & set(tr.data.val_tsdfs)) == 0
    # every TSDF pairs with all grasps of its target, from every grasp view
    t = int(tr.data.train_tsdfs[0])
    r = int(tr.data.ds.tsdf_scene[t])
    views = np.flatnonzero(tr.data.ds.view_scene == r)
    assert len(tr.data.grasps_of(t)) == int(tr.data.ds.view_grasp_start[views[-1] + 1] - tr.data.ds.view_grasp_start[views[0]])
    first = [tr.train_step(tr.data.train_tsdfs[:4])["quality"] for _ in range(3)]
    for _ in range(60):
        last = tr.train_step(tr.data.train_tsdfs[np.random.default_rng(_).choice(len(tr.data.train_tsdfs), 4)])["quality"]
    assert last < np.mean(first)
    m = tr.run()
    assert m["epoch"] == 1 and 0.0 <= m["auc"] <= 1.0 and set(m["by_tilt"]) <= {"0-15", "15-30", "30-45", "45-60", "60-90"}
    best = load_grasp6d(tmp_path / "run" / "best.pt")
    assert best.calibration.method == "platt"
    tr2 = Grasp6DTrainer(data, tmp_path / "run", Grasp6DTrainConfig(**{**cfg.__dict__, "epochs": 2}), resume=True,
                         show_progress=False)
    assert tr2.epoch == 1 and tr2.step == tr.step
    tr2.run()
    assert tr2.epoch == 2 and tr2.step == tr.step + tr.steps_per_epoch


def test_raw_quality_is_the_smoothed_sigmoid_and_calibration_keeps_the_order(box_volume):
    scene, vol = box_volume
    lo_n = (np.array(scene.bbox.lo) - vol.T_world_task[:3, 3]) / vol.size - 0.5
    hi_n = (np.array(scene.bbox.hi) - vol.T_world_task[:3, 3]) / vol.size - 0.5
    net = PeakNet([lo_n + 0.25 * (hi_n - lo_n), lo_n + 0.75 * (hi_n - lo_n)])
    net.calibration = QualityCalibration(method="platt", a=1.1, b=-1.6)
    raw = Grasp6DDetector(net, cfg=Grasp6DDetectorConfig(min_quality=0.0, quality="raw")).detect(
        vol, scene.bbox, None, torch.Generator())
    cal = Grasp6DDetector(net, cfg=Grasp6DDetectorConfig(min_quality=0.0)).detect(vol, scene.bbox, None, torch.Generator())
    np.testing.assert_array_equal(raw.centers, cal.centers)
    np.testing.assert_allclose(raw.qualities, raw.extras["raw_quality"])
    z = np.log(raw.qualities / (1 - raw.qualities))
    np.testing.assert_allclose(cal.qualities, 1 / (1 + np.exp(-(1.1 * z - 1.6))), rtol=1e-6)


def test_train_6dof_command_trains_and_exports_a_loadable_checkpoint(tmp_path, capsys):
    from acevis.cli import main
    from acevis.train.dataset import write_shard
    from acevis.train.synthetic import synthetic_shard

    (tmp_path / "data").mkdir()
    for i, seeds in enumerate((list(range(0, 8)), list(range(8, 16)))):
        a, m = synthetic_shard(seeds)
        write_shard(tmp_path / "data" / f"shard_{i:05d}.npz", a, m)
    dst = tmp_path / "weights" / "g.pt"
    rc = main(["train-6dof", "--data", str(tmp_path / "data"), "--out", str(tmp_path / "run"), "--epochs", "1",
               "--batch-tsdfs", "4", "--grasps-per-tsdf", "8", "--hidden", "16", "--blocks", "1", "--feat-dim", "4",
               "--unet-base", "4", "--val-fraction", "0.25", "--quiet", "--export", str(dst)])
    assert rc == 0 and "exported" in capsys.readouterr().out
    sidecar = dst.with_name("g.pt.sha256").read_text().split()
    assert sidecar[1] == "g.pt"
    net = load_grasp6d(dst)
    assert net.cfg.feat_dim == 4 and net.calibration.method == "platt" and net.checkpoint_meta["step"] == 6


def test_init_from_fine_tunes_a_trained_detector_and_refuses_a_wrong_one(tmp_path):
    import torch

    from acevis.train.dataset import write_shard
    from acevis.train.grasp6d import Grasp6DTrainConfig, Grasp6DTrainer
    from acevis.train.synthetic import synthetic_shard

    data = tmp_path / "data"
    data.mkdir()
    a, m = synthetic_shard(list(range(0, 12)))
    write_shard(data / "shard_00000.npz", a, m)
    small = dict(batch_tsdfs=4, grasps_per_tsdf=16, hidden=32, blocks=1, feat_dim=8, unet_base=8, val_fraction=0.25, seed=3)
    first = Grasp6DTrainer(data, tmp_path / "a", Grasp6DTrainConfig(epochs=1, **small), show_progress=False)
    first.run()
    init = tmp_path / "a" / "best.pt"
    # the config's architecture differs: the checkpoint's wins, its weights are the start, step 0
    tuned = Grasp6DTrainer(data, tmp_path / "b", Grasp6DTrainConfig(epochs=1, init_from=str(init),
                                                                   **{**small, "hidden": 64}), show_progress=False)
    assert tuned.step == 0 and tuned.net.cfg.hidden == 32 and tuned.net.calibration.method != "platt"
    for (k, v), w in zip(tuned.net.state_dict().items(), first.net.state_dict().values(), strict=True):
        assert torch.equal(v, w), k
    tuned.run()
    lines = [json.loads(ln) for ln in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert [d["epoch"] for d in lines] == [0, 1] and lines[0]["init_from"] == str(init)  # before, after
    meta = load_grasp6d(tmp_path / "b" / "best.pt")
    assert meta.calibration.method == "platt"
    from acevis.core.grasp6d.checkpoint import load_grasp6d_checkpoint

    before = load_grasp6d_checkpoint(tmp_path / "b" / "best.pt")["meta"]["metrics_before"]
    assert before["epoch"] == 0 and before["auc"] == lines[0]["auc"]  # the start, in the file itself
    # the starting file overwritten (as --export to the shipped path does), then --resume: the lineage
    # still names the network training started from, not the file now at that path
    import hashlib
    import shutil

    start_sha = hashlib.sha256(init.read_bytes()).hexdigest()
    shutil.copy(tmp_path / "b" / "best.pt", init)
    assert hashlib.sha256(init.read_bytes()).hexdigest() != start_sha
    resumed = Grasp6DTrainer(data, tmp_path / "b", Grasp6DTrainConfig(epochs=2, init_from=str(init), **small),
                             resume=True, show_progress=False)
    assert resumed.epoch == 1
    resumed.run()
    for name in ("last.pt", "best.pt"):
        assert load_grasp6d_checkpoint(tmp_path / "b" / name)["meta"]["init_from_sha256"] == start_sha, name
    # --resume must keep the held-out split and the measured subset: another value is one line, naming it
    from acevis.train.resume import ResumeConfigError

    for field, value in (("val_max_tsdfs", 7), ("val_fraction", 0.5), ("seed", 4)):
        with pytest.raises(ResumeConfigError, match=rf"{field} = {value!r}, but the run in .* used"):
            Grasp6DTrainer(data, tmp_path / "b", Grasp6DTrainConfig(epochs=3, init_from=str(init), **{**small, field: value}),
                           resume=True, show_progress=False)
    with pytest.raises(Exception, match="nothing.pt"):
        Grasp6DTrainer(data, tmp_path / "c", Grasp6DTrainConfig(epochs=1, init_from=str(tmp_path / "nothing.pt"), **small),
                       show_progress=False)
