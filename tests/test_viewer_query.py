"""The query camera: its own colour (no candidate-score colour, not the chosen view's magenta) and
size, with a legend entry; a model result for a view outside the views the model was trained on
says so, one inside does not."""

from __future__ import annotations

import numpy as np
import pytest
from browser import untrained_model_scorer, viewer_episode

from acevis.core.geometry import look_at
from acevis.viewer import colormaps as cm
from acevis.viewer.view_range import ViewRange, range_hint, trained_range, view_geometry


def test_the_trained_range_is_datagens():
    from acevis.train.datagen import DatagenConfig

    c, r = DatagenConfig(), trained_range()
    assert (r.polar_max_deg, r.distance_min, r.distance_max) == (c.polar_max_deg, c.distance_min, c.distance_max)


def test_view_geometry_and_the_hint_name_what_is_out():
    centre = np.array([0.5, 0.0, 0.05])
    r = ViewRange(60.0, 0.30, 0.55)
    inside = look_at(centre + 0.4 * np.array([np.sin(np.radians(30)), 0.0, np.cos(np.radians(30))]), centre)
    polar, dist, off = view_geometry(inside, centre)
    assert polar == pytest.approx(30.0) and dist == pytest.approx(0.4) and off == pytest.approx(0.0, abs=1e-6)
    assert range_hint(inside, centre, r) is None
    far_low = look_at(centre + 1.0 * np.array([np.sin(np.radians(80)), 0.0, np.cos(np.radians(80))]), centre)
    hint = range_hint(far_low, centre, r)
    assert hint is not None and "polar angle 80° (trained ≤ 60°)" in hint
    assert "1.00 m from the target (trained 0.30–0.55 m)" in hint and "looks" not in hint
    away = look_at(inside[:3, 3], centre + np.array([0.0, 0.3, 0.0]))  # in range, looking beside the target
    assert "looks" in range_hint(away, centre, r)


def test_the_query_colour_is_no_score_colour_nor_magenta():
    table = np.asarray(cm.VIRIDIS, np.float64).reshape(-1, 3)
    q = np.asarray(cm.QUERY_RGB, np.float64)
    assert np.abs(table - q).sum(-1).min() > 120  # far from every candidate-score colour
    for other in (cm.CHOSEN_RGB, cm.BEST_GRASP_RGB, cm.TARGET_RGB, cm.UNREACHABLE_RGB):
        assert np.abs(np.asarray(other) - q).sum() > 150


def test_the_query_camera_is_drawn_in_its_colour_larger_with_a_legend_and_the_hint_shows():
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.imagine_panel import QUERY_FRUSTUM_SCALE
    from acevis.viewer.layers import FRUSTUM_SCALE

    ep = viewer_episode(t_max=2)
    with ViewerApp([ep], port=0, scorers=[untrained_model_scorer()], warm_up=False) as app:
        rec = ep.steps[0]
        app.imagine.set_query(rec.candidates[1].T_world_cam)
        fr = app.scene.get_handle_by_name("/query/gizmo/frustum")
        assert tuple(fr.color) == cm.QUERY_RGB and fr.scale == QUERY_FRUSTUM_SCALE > 1.25 * FRUSTUM_SCALE * 1.3
        assert tuple(app.imagine.legend.image[0, 0]) == cm.QUERY_RGB
        app.imagine.imagine()
        assert app.imagine.range_hint is None and "outside" not in app.imagine.result.content
        c = ep.start.setup.target_bbox.center
        app.imagine.set_query(look_at(c + np.array([-1.2, -0.6, 0.3]), c))  # a far, low browser-like view
        app.imagine.imagine()
        assert app.imagine.range_hint is not None
        assert "outside the views the model was trained on" in app.imagine.result.content
        assert "from the target (trained 0.30–0.55 m)" in app.imagine.result.content
        app.set_step(1)  # the result is cleared, and its hint with it
        assert app.imagine.range_hint is None
