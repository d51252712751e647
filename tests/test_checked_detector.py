"""detector=checked: the shipped network's grasps on a seen sphere, kept only where the geometric
tests pass, re-centred along their closing axis, with the network's own quality; a grasp that
closes on air is dropped; rescoring maps back to the input rows; every policy accepts it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import observed_sphere

from acevis.core.grasp import GraspSet
from acevis.core.views import view_direction


@pytest.fixture(scope="module")
def detectors():
    from acevis.core.checked import CheckedModelDetector
    from acevis.core.imagine import ModelGraspDetector

    inner = ModelGraspDetector()
    return inner, CheckedModelDetector(inner)


def test_checked_grasps_are_the_networks_that_pass_the_geometric_tests(detectors):
    inner, checked = detectors
    bbox, _intr, vol, T0 = observed_sphere(eye=(0.5, 0.0, 0.45))
    # seed 1: with the round-4 network none of seed 0's grasps from this tilted view pass the geometric tests
    raw = inner.detect(vol, bbox, view_direction(T0), torch.Generator().manual_seed(1))
    out = checked.check(vol, raw, bbox)
    passed = checked.geometric.score(vol, raw.poses, bbox)
    assert len(out) > 0 and len(out) <= len(raw)
    assert sorted(out.extras["index"].tolist()) == sorted(passed.extras["index"].tolist())
    idx = out.extras["index"]
    np.testing.assert_array_equal(out.qualities, raw.qualities[idx])  # the network's quality
    assert np.all(np.diff(out.qualities) <= 0)  # best first
    np.testing.assert_allclose(out.rotations, raw.rotations[idx], atol=1e-6)
    shift = out.centers - raw.centers[idx]  # re-centred along the closing axis only
    along = np.einsum("ni,ni->n", shift, raw.rotations[idx][:, :, 1])
    np.testing.assert_allclose(shift, along[:, None] * raw.rotations[idx][:, :, 1], atol=1e-5)
    again = checked.geometric.score(vol, out.poses, bbox)  # a checked grasp passes again
    assert len(again) == len(out)


def test_a_grasp_closing_on_air_is_dropped_and_rescore_maps_to_the_input_rows(detectors):
    inner, checked = detectors
    bbox, _intr, vol, T0 = observed_sphere(eye=(0.5, 0.0, 0.45))
    raw = inner.detect(vol, bbox, view_direction(T0), torch.Generator().manual_seed(1))
    good = checked.check(vol, raw, bbox)
    assert len(good)
    air = good.select(np.array([0]))
    air.centers[0] += np.array([0.0, 0.0, 0.12])  # 12 cm above the sphere: nothing between the fingers
    both = GraspSet(np.concatenate([air.centers, good.centers[:1]]), np.concatenate([air.rotations, good.rotations[:1]]),
                    np.concatenate([air.widths, good.widths[:1]]), np.array([0.99, 0.5]))
    kept = checked.check(vol, both, bbox)
    assert kept.extras["index"].tolist() == [1]
    res = checked.rescore(vol, both, bbox)
    assert res.extras["index"].tolist() == [1]
    np.testing.assert_allclose(res.qualities, inner.rescore(vol, both.select(np.array([1])), bbox).qualities, atol=1e-6)


def test_checked_needs_the_tsdf_not_features(detectors):
    inner, checked = detectors
    bbox, _intr, vol, T0 = observed_sphere()
    feats = inner.encode(vol)
    with pytest.raises(TypeError, match="needs the TSDF"):
        checked.check(feats, inner.detect(vol, bbox, view_direction(T0), torch.Generator().manual_seed(0)), bbox)


@pytest.mark.parametrize("policy", ["ace-nbv", "top-view", "breyer-ig", "giga-nbv"])
def test_every_policy_takes_detector_checked(policy):
    from acevis.core.checked import CheckedModelDetector
    from acevis.core.policies import make_policy

    p = make_policy(policy, detector="checked")
    assert isinstance(p.detector, CheckedModelDetector)
    assert p.checkpoint_hash and p.checkpoint_hash == p.detector.checkpoint_hash
