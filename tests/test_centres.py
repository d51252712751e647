"""Grasp centres: the observed surface of a TSDF and the per-view sampler shared by datagen and inference."""

from __future__ import annotations

import numpy as np
import torch
from conftest import render_sphere_on_plane
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.core.centres import (
    DEFAULT_CENTRES,
    MAX_DEPTH_IN,
    in_front_of_surface,
    observed_surface,
    sample_view_centres,
)
from acevis.core.geometry import Bbox, CameraIntrinsics, look_at, task_frame_for_bbox
from acevis.core.tsdf import TSDFVolume

CENTRE = np.array([0.5, 0.0, 0.04])
RADIUS = 0.04


def _sphere_volume(eyes):
    bbox = Bbox.from_arrays(CENTRE - RADIUS, CENTRE + RADIUS)
    intr = CameraIntrinsics.from_fov(160, 120, 42.5)
    vol = TSDFVolume(task_frame_for_bbox(bbox))
    for eye in eyes:
        T = look_at(eye, CENTRE)
        vol.integrate(render_sphere_on_plane(intr, T, CENTRE, RADIUS), intr, T)
    return vol, bbox


def test_observed_surface_lies_on_the_seen_side_of_the_sphere():
    eye = np.array([0.2, 0.0, 0.35])
    vol, bbox = _sphere_volume([eye])
    s = observed_surface(vol, bbox)
    assert len(s) > 30
    on_sphere = s.points[:, 2] > 0.006  # the bbox reaches down to the table, which is surface too
    assert np.abs(s.points[~on_sphere, 2]).max() < 0.006
    s.points, s.normals = s.points[on_sphere], s.normals[on_sphere]
    r = np.linalg.norm(s.points - CENTRE, axis=1)
    err = np.abs(r - RADIUS)
    assert np.median(err) < 0.0025 and np.quantile(err, 0.9) < 0.0075, "on the zero crossing (within a voxel)"
    outward = (s.points - CENTRE) / r[:, None]
    assert np.median(np.sum(outward * s.normals, 1)) > 0.9, "normals point out of the sphere"
    to_cam = (eye - s.points) / np.linalg.norm(eye - s.points, axis=1, keepdims=True)
    assert np.mean(np.sum(to_cam * outward, 1) > -0.1) > 0.95, "only what the camera saw"
    assert bbox.contains(s.points).all()


def test_view_centres_face_the_view_and_go_behind_the_surface():
    from acevis.core.centres import CentreDistribution

    vol, bbox = _sphere_volume([[0.2, 0.0, 0.35], [0.8, 0.0, 0.35]])
    s = observed_surface(vol, bbox)
    views = np.array([[1.0, 0.0, -0.2], [-1.0, 0.0, -0.2]])  # from the -x side, from the +x side
    views /= np.linalg.norm(views, axis=1, keepdims=True)
    n = 400
    c = sample_view_centres(s, bbox, views, n, torch.Generator().manual_seed(0))
    c0 = sample_view_centres(s, bbox, views, n, torch.Generator().manual_seed(0), CentreDistribution(max_depth_in=0.0))
    assert c.shape == c0.shape == (2, n, 3)
    n_s = DEFAULT_CENTRES.n_surface(n)
    # the uniform share is the same for both views and lies in the grown bbox
    np.testing.assert_array_equal(c[0, n_s:], c[1, n_s:])
    m = DEFAULT_CENTRES.bbox_margin
    assert np.all((c[0, n_s:] >= bbox.lo - m) & (c[0, n_s:] <= bbox.hi + m))
    # the surface points picked for a view face it: the -x half for the view from -x, and vice versa
    # (points on the table inside the bbox face both views)
    x0 = c0[:, :n_s, 0] - CENTRE[0]
    on_sphere = c0[:, :n_s, 2] > 0.006
    assert on_sphere.mean() > 0.5
    assert np.mean(x0[0][on_sphere[0]] < 0.01) > 0.9 and np.mean(x0[1][on_sphere[1]] > -0.01) > 0.9
    # ... and are pushed 0 .. MAX_DEPTH_IN along the view
    push = c[:, :n_s] - c0[:, :n_s]
    depth = np.einsum("knj,kj->kn", push, views)
    np.testing.assert_allclose(push, depth[..., None] * views[:, None], atol=1e-12)
    assert depth.min() >= 0 and depth.max() <= MAX_DEPTH_IN and depth.std() > 0.01


def test_no_observed_surface_means_uniform_centres():
    vol = TSDFVolume(task_frame_for_bbox(Bbox.from_arrays(CENTRE - RADIUS, CENTRE + RADIUS)))
    bbox = Bbox.from_arrays(CENTRE - RADIUS, CENTRE + RADIUS)
    s = observed_surface(vol, bbox)
    assert len(s) == 0
    c = sample_view_centres(s, bbox, np.array([[0.0, 0.0, -1.0]]), 50, torch.Generator().manual_seed(0))
    m = DEFAULT_CENTRES.bbox_margin
    assert c.shape == (1, 50, 3) and np.all((c >= bbox.lo - m) & (c <= bbox.hi + m))


def test_auto_sampling_follows_the_checkpoint():
    from acevis.core.imagine import resolve_centre_sampling
    from acevis.core.model import ACENBVModel

    m = ACENBVModel()
    assert resolve_centre_sampling(m, "auto") == "uniform"  # checkpoints from before datagen v2
    m.checkpoint_meta = {"centre_sampling": "surface"}
    assert resolve_centre_sampling(m, "auto") == "surface" and resolve_centre_sampling(m, "uniform") == "uniform"
    import pytest

    with pytest.raises(ValueError, match="centre sampling"):
        resolve_centre_sampling(m, "everywhere")


@given(st.floats(0.2, 0.9), st.floats(0.0, 2 * np.pi), st.floats(0.008, 0.06))
@settings(max_examples=25, deadline=None)
def test_in_front_of_surface_is_the_seen_free_side_of_the_sphere(u, phi, offset):
    """Along any ray from the centre towards the camera's side of the sphere: a point ``offset``
    outside the surface is in front of it (the map saw free space there, within the truncation or
    beyond), a point inside the sphere is not (behind the surface); nor is a point off the cube."""
    vol, _ = SEEN_SPHERE
    d = np.array([np.sqrt(1 - u**2) * np.cos(phi), np.sqrt(1 - u**2) * np.sin(phi), u])  # upper half
    d = d if d @ (EYE - CENTRE) > 0.3 * np.linalg.norm(EYE - CENTRE) else (EYE - CENTRE) / np.linalg.norm(EYE - CENTRE)
    outside = CENTRE + (RADIUS + offset) * d
    inside = CENTRE + (RADIUS - offset / 2) * d
    got = in_front_of_surface(vol, np.stack([outside, inside]))
    assert got.tolist() == [True, False]
    # the threshold: 1 (truncation) never masks; a (2, 3) batch keeps its shape
    assert not in_front_of_surface(vol, np.stack([outside, inside]), free_tsdf=1.0).any()
    assert in_front_of_surface(vol, np.stack([outside, inside])[None]).shape == (1, 2)
    assert not in_front_of_surface(vol, np.array([[5.0, 5.0, 5.0]])).any()  # outside the cube


EYE = np.array([0.2, 0.0, 0.35])
SEEN_SPHERE = _sphere_volume([EYE])
