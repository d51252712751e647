"""imagine(): one batched call for K views x N centres gives per-view grasps, quality maps aligned with
the imagined depth and scores; ModelGraspDetector is the loop's detector and encodes once per step."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.centres import in_front_of_surface
from acevis.core.geometry import (
    Bbox,
    CameraIntrinsics,
)
from acevis.core.imagine import ModelGraspDetector, encode_volume, imagine, quality_maps
from acevis.core.model import ACENBVModel
from acevis.core.records import CandidateView
from acevis.core.views import breyer_candidate_views


def grown(bbox: Bbox) -> Bbox:
    """Where centres may lie: surface points in the bbox pushed up to MAX_DEPTH_IN along a view."""
    from acevis.core.centres import BBOX_MARGIN, MAX_DEPTH_IN

    m = MAX_DEPTH_IN + BBOX_MARGIN + 1e-9
    return Bbox.from_arrays(bbox.lo - m, bbox.hi + m)


@pytest.fixture(scope="module")
def setup(request):
    from conftest import observed_sphere

    torch.manual_seed(0)
    model = ACENBVModel().eval()
    bbox, intr, vol, T0 = observed_sphere()
    return model, bbox, vol, intr, T0


def test_imagine_shapes_and_consistency(setup):
    model, bbox, vol, intr, _ = setup
    views = breyer_candidate_views(bbox)
    K, N = len(views), 128
    im = imagine(model, vol, bbox, views, intr, n_centres=N, depth_hw=(30, 40), generator=torch.Generator().manual_seed(1))
    assert im.centres.shape == (K, N, 3) and grown(bbox).contains(im.centres.reshape(-1, 3)).all()
    assert im.qualities.shape == im.angles.shape == im.widths.shape == (K, N)
    assert im.rotations.shape == (K, N, 3, 3)
    assert im.quality_maps.shape == (K, 30, 40) and im.depth.shape == (K, 30, 40)
    assert im.quality_maps.dtype == np.float32 and im.depth.dtype == np.float32
    np.testing.assert_allclose(im.scores, im.qualities.max(1))
    # grasp view of view k = its optical axis
    np.testing.assert_allclose(im.rotations[:, :, :, 2], np.broadcast_to(views[:, None, :3, 2], (K, N, 3)), atol=1e-9)
    # each map holds the max quality of the centres projecting into a pixel, NaN elsewhere
    for k in (0, 7):
        qm = im.quality_maps[k]
        assert np.isfinite(qm).any() and np.isnan(qm).any()
        assert np.nanmax(qm) == pytest.approx(im.scores[k], abs=1e-6)
    g = im.grasps(3)
    assert len(g) == N and np.allclose(g.qualities, im.qualities[3])
    cands = im.candidate_views(np.arange(K) % 2 == 0)
    assert isinstance(cands[0], CandidateView)
    np.testing.assert_array_equal(cands[0].quality_map, im.quality_maps[0])
    np.testing.assert_array_equal(cands[2].imagined_depth, im.depth[2])
    assert cands[4].score == im.scores[4]
    assert [c.reachable for c in cands[:3]] == [True, False, True]
    # the same call one view at a time gives the same numbers
    one = imagine(model, encode_volume(model, vol), bbox, views[5:6], intr, depth_hw=(30, 40), centres=im.centres[5:6])
    np.testing.assert_allclose(one.qualities[0], im.qualities[5], atol=1e-5)
    np.testing.assert_allclose(one.depth[0], im.depth[5], atol=1e-4)
    nodepth = imagine(model, vol, bbox, views, intr, depth_hw=None, centres=im.centres)
    assert nodepth.depth is None and nodepth.quality_maps.shape == (K, 30, 40)


def test_quality_map_projection_by_hand():
    intr = CameraIntrinsics(4, 3, 2.0, 2.0, 1.5, 1.0)
    T = np.eye(4)  # camera at the origin looking along +z
    centres = np.array([[0.0, 0.0, 1.0], [0.001, 0.0, 1.0], [0.5, 0.0, 1.0], [0.0, 0.0, -1.0]])
    q = np.array([[0.2, 0.7, 0.4, 0.9]])
    m = quality_maps(centres, q, T[None], intr)[0]
    # (0,0,1) and (0.001,0,1) -> u = round(1.5) = 2, v = 1: max 0.7; (0.5,0,1) -> u = round(2.5) = 2?
    u = np.round(2.0 * centres[:3, 0] / centres[:3, 2] + 1.5).astype(int)
    assert u.tolist() == [2, 2, 2]
    assert m[1, 2] == pytest.approx(0.7)  # the point behind the camera is ignored
    assert np.isnan(m).sum() == 11


def test_model_grasp_detector_world_frame_and_caching(setup):
    model, bbox, shared, intr, T0 = setup
    vol = shared.snapshot().to_volume()  # this test integrates into it: not the module's volume
    det = ModelGraspDetector(model=model, n_centres=64)
    calls = []
    orig = model.encode
    model.encode = lambda g: (calls.append(1), orig(g))[1]
    try:
        view_dir = T0[:3, 2]
        gs = det.detect(vol, bbox, view_dir, torch.Generator().manual_seed(0))
        seen = vol.snapshot()
        f = det.encode(vol)
        im = imagine(model, f, bbox, breyer_candidate_views(bbox), intr, n_centres=32, depth_hw=None)
        assert len(calls) == 1, "detector and planner must share one encoding per step"
        vol.integrate(np.zeros((120, 160), np.float32) + 0.5, intr, T0)  # the TSDF changes -> re-encode
        det.detect(vol, bbox, view_dir, torch.Generator().manual_seed(0))
        assert len(calls) == 2
    finally:
        model.encode = orig
    # the 64 centres less those the map saw in front of the sphere (none of the kept ones is there)
    every = ModelGraspDetector(model=model, n_centres=64, centre_free_tsdf=1.0)
    all64 = every.detect(seen.to_volume(), bbox, view_dir, torch.Generator().manual_seed(0))
    assert len(all64) == 64
    assert 0 < len(gs) < 64 and not in_front_of_surface(seen, gs.centers).any()
    assert len(gs) == 64 - int(in_front_of_surface(seen, all64.centers).sum())
    assert grown(bbox).contains(gs.centers).all()
    assert np.all(np.diff(gs.qualities) <= 0), "sorted by decreasing quality"
    np.testing.assert_allclose(gs.rotations[:, :, 2], np.broadcast_to(view_dir / np.linalg.norm(view_dir), (len(gs), 3)), atol=1e-9)
    assert np.all((gs.widths >= 0) & (gs.widths <= 0.08))
    assert im.scores.shape == (16,)


def test_rescore_on_the_same_tsdf_reproduces_the_detection(setup):
    model, bbox, vol, intr, T0 = setup
    det = ModelGraspDetector(model=model, n_centres=32)
    gs = det.detect(vol, bbox, T0[:3, 2], torch.Generator().manual_seed(3))
    shuffled = gs.select(np.random.default_rng(0).permutation(len(gs)))
    again = det.rescore(vol, shuffled, bbox)
    assert len(again) == len(gs)
    np.testing.assert_allclose(again.qualities, gs.qualities, atol=1e-6)  # best first, same numbers
    np.testing.assert_allclose(again.centers, shuffled.centers[again.extras["index"]])
    np.testing.assert_allclose(again.rotations[:, :, 2], shuffled.rotations[again.extras["index"], :, 2], atol=1e-9)


def test_imagination_with_the_c_kernels_equals_the_torch_code(monkeypatch):
    """The shipped checkpoint on the bench scene (16 views x 512 centres, 40x30 depth): the tri-plane
    sampling and the depth grid's trilinear lookups in the C kernels (acevis.core.ckernel) give the
    torch code's qualities, angles, widths and depth within 1e-5 (in fact bit for bit)."""
    from conftest import skip_without_kernels

    from acevis.bench.model import _scene
    from acevis.core.model import load_model

    skip_without_kernels()
    torch.manual_seed(0)
    model = load_model()
    bbox, intr, vol = _scene()
    views = breyer_candidate_views(bbox)
    centres = bbox.lo + np.random.default_rng(1).uniform(0, 1, (512, 3)) * bbox.size
    got = {}
    for flag in ("0", "1"):
        monkeypatch.setenv("ACEVIS_CKERNEL", flag)
        feats = encode_volume(model, vol)
        got[flag] = imagine(model, feats, bbox, views, intr, depth_hw=(30, 40), centres=centres)
    a, b = got["0"], got["1"]
    for name in ("qualities", "angles", "widths"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), atol=1e-5, rtol=0, err_msg=name)
    assert a.depth is not None and b.depth is not None and (a.depth > 0).mean() > 0.1
    np.testing.assert_allclose(b.depth, a.depth, atol=1e-5, rtol=0)


from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10**6), K=st.integers(1, 5), N=st.integers(1, 9))
def test_world_rotations_once_per_view_equal_the_per_grasp_product(seed, K, N):
    """predict_grasps_world's rotations (reference axes and their world images once per view) against
    ``R_world_task @ rotation_from_view_angle(views per grasp, angles)``, views near +-x included."""
    from scipy.spatial.transform import Rotation

    from acevis.core.grasp import rotation_from_view_angle
    from acevis.core.imagine import _world_rotations

    rng = np.random.default_rng(seed)
    v = rng.normal(size=(K, 3))
    v[0] = [rng.choice([-1.0, 1.0]), 0.1 * rng.normal(), 0.1 * rng.normal()]
    a = rng.uniform(-np.pi, np.pi, (K, N))
    Rw = Rotation.random(random_state=seed).as_matrix()
    ref = Rw @ rotation_from_view_angle(np.broadcast_to(v[:, None], (K, N, 3)), a)
    np.testing.assert_allclose(_world_rotations(Rw, v, a), ref, atol=1e-12, rtol=0)
