"""Candidate view sets: poses on the sphere around the target."""

from __future__ import annotations

import numpy as np

from acevis.core.geometry import Bbox
from acevis.core.views import breyer_candidate_views, top_view, view_direction


def test_candidate_views_look_at_the_target_from_the_sphere():
    bbox = Bbox.from_arrays(np.array([0.4, -0.05, 0.0]), np.array([0.5, 0.05, 0.1]))
    T = breyer_candidate_views(bbox, 0.3, (15.0, 30.0), 8)
    assert T.shape == (16, 4, 4)
    offs = T[:, :3, 3] - bbox.center
    np.testing.assert_allclose(np.linalg.norm(offs, axis=1), 0.05 + 0.3, atol=1e-12)
    np.testing.assert_allclose(view_direction(T), -offs / np.linalg.norm(offs, axis=1, keepdims=True), atol=1e-12)
    polar = np.rad2deg(np.arccos(offs[:, 2] / np.linalg.norm(offs, axis=1)))
    np.testing.assert_allclose(polar, [15.0] * 8 + [30.0] * 8, atol=1e-9)


def test_a_polar_angle_of_zero_adds_the_top_down_view_once():
    bbox = Bbox.from_arrays(np.array([0.4, -0.05, 0.0]), np.array([0.5, 0.05, 0.1]))
    T = breyer_candidate_views(bbox, 0.3, (0.0, 15.0, 30.0), 8)
    assert T.shape == (17, 4, 4)  # 1 + 8 + 8: not 8 copies of the pole
    np.testing.assert_allclose(view_direction(T[0]), [0.0, 0.0, -1.0], atol=1e-12)
    # the top-view baseline's view (0.3 m above a bbox of height 0.1 -> the same sphere point)
    np.testing.assert_allclose(T[0][:3, 3], top_view(bbox, 0.35)[:3, 3], atol=1e-12)
    np.testing.assert_allclose(T[1:], breyer_candidate_views(bbox, 0.3, (15.0, 30.0), 8), atol=1e-12)
