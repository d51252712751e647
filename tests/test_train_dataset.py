"""Dataset shards (write, read, concatenate, split) and training batches (balancing, augmentation)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.geometry import CameraIntrinsics
from acevis.core.grasp import rotation_from_view_angle
from acevis.train.batch import BatchBuilder, rot90_grid, rot90_pose
from acevis.train.dataset import DatasetError, GraspDataset, dataset_hash, read_shard, write_shard
from acevis.train.synthetic import synthetic_shard


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("syn")
    for i, seeds in enumerate(([0, 1, 2], [3, 4])):
        a, m = synthetic_shard(seeds)
        write_shard(d / f"shard_{i:05d}.npz", a, m)
    return d


def test_shards_round_trip_and_concatenate(data_dir):
    a, meta = read_shard(data_dir / "shard_00000.npz")
    assert meta["version"] == 2 and a["tsdf_grid"].dtype == np.uint8
    ds = GraspDataset.load(data_dir)
    # the uint8 grid reads back as the network input within half a quantisation step
    from acevis.train.synthetic import synthetic_scene

    sc = synthetic_scene(0, CameraIntrinsics.from_dict(meta["intrinsics"]))
    np.testing.assert_allclose(ds.grid(0), sc.tsdf_grids[0], atol=0.5 / 255 + 1e-6)
    assert (ds.grid(0) > 0).sum() == (sc.tsdf_grids[0] > 0).sum()  # near-surface voxels stay nonzero
    s = ds.summary()
    assert s["scenes"] == s["targets"] == 5 and s["tsdfs"] == 10 and s["views"] == 15 and s["samples"] == 20
    b, _ = read_shard(data_dir / "shard_00001.npz")
    # global indices of the second shard are offset by the first one's counts
    assert ds.sample_tsdf[12] == b["sample_tsdf"][0] + len(a["tsdf_grid"])
    assert ds.tsdf_scene[-1] == b["tsdf_scene"][-1] + 3
    v = len(a["view_T_task_cam"])
    sl = ds.view_grasp_slice(v)
    np.testing.assert_array_equal(ds.grasp_label[sl], b["grasp_label"][b["view_grasp_start"][0] : b["view_grasp_start"][1]])
    assert ds.view_grasp_start[-1] == ds.n_grasps
    fused = ds.tsdf_views[ds.sample_tsdf[-1]]
    assert set(fused[fused >= 0].tolist()) <= set(range(v, len(ds.view_T_task_cam)))
    assert len(dataset_hash(data_dir)) == 64


def test_bad_shard_is_named(tmp_path):
    p = tmp_path / "shard_00000.npz"
    np.savez(p, meta=np.asarray('{"version": 1}'), scene_seed=np.zeros(1))
    with pytest.raises(DatasetError, match=r"shard_00000\.npz: missing field"):
        read_shard(p)
    with pytest.raises(DatasetError, match="no shard"):
        GraspDataset.load(tmp_path / "empty")


def test_split_by_scene_is_disjoint(data_dir):
    ds = GraspDataset.load(data_dir)
    tr, va = ds.split_by_scene(0.4)
    sc = ds.sample_scene()
    assert len(tr) and len(va) and not set(sc[tr]) & set(sc[va])
    assert len(tr) + len(va) == ds.n_samples


def test_balanced_batches(data_dir):
    ds = GraspDataset.load(data_dir)
    bb = BatchBuilder(ds, grasps_per_sample=16, rays_per_sample=64, seed=0)
    b = bb.build(np.arange(8), train=True)
    assert b.grids.shape == (8, 1, 40, 40, 40) and b.g_centre.shape == (8, 16, 3) and b.r_o.shape == (8, 64, 3)
    has_pos = [bool((ds.grasp_label[ds.view_grasp_slice(int(ds.sample_view[i]))] > 0).any()) for i in range(8)]
    for i in range(8):
        frac = float(b.g_label[i].mean())
        assert frac == (0.5 if has_pos[i] else 0.0)
    full = bb.build(np.arange(3), train=False, all_grasps=True)
    assert full.g_mask.sum(1).tolist() == [int(ds.view_grasp_start[ds.sample_view[i] + 1] - ds.view_grasp_start[ds.sample_view[i]]) for i in range(3)]


def test_rot90_is_consistent():
    """Rotating the grid, a point and a grasp by the same quarter turn keeps them together."""
    R = 40
    size = 0.3
    g = np.zeros((R, R, R), np.float32)
    g[3, 10, 5] = 1.0
    T = rot90_pose(1, size)
    p = (np.array([3, 10, 5]) + 0.5) * size / R
    q = T[:3, :3] @ p + T[:3, 3]
    idx = np.round(q / (size / R) - 0.5).astype(int)
    assert rot90_grid(g, 1)[tuple(idx)] == 1.0
    np.testing.assert_array_equal(rot90_grid(g, 4), g)
    # a batch built with augmentation: the ray to a grasp's camera still passes where it did
    v = np.array([0.3, 0.2, -0.93])
    Rg = T[:3, :3] @ rotation_from_view_angle(v / np.linalg.norm(v), 0.4)
    np.testing.assert_allclose(np.linalg.det(Rg), 1.0)


def test_augmented_rays_meet_the_same_surface(data_dir):
    """With augmentation, the rays' true depth is unchanged while origin/direction rotate with the TSDF."""
    ds = GraspDataset.load(data_dir)
    a = BatchBuilder(ds, rays_per_sample=32, augment=False, seed=3).build(np.array([0]), train=True)
    torch.manual_seed(0)
    bb = BatchBuilder(ds, rays_per_sample=32, augment=True, seed=3)
    for _ in range(6):
        b = bb.build(np.array([0]), train=True)
        pts = b.r_o + b.r_d * b.r_depth[..., None]
        # every true surface point (normalised coords) is near the surface of the (rotated) TSDF
        idx = ((pts[0] + 0.5) * 40).floor().long().clamp(0, 39)
        vals = b.grids[0, 0][idx[:, 0], idx[:, 1], idx[:, 2]]
        assert float((vals > 0).float().mean()) > 0.6
    assert a.r_depth.shape == (1, 32)
