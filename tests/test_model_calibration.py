"""Grasp-quality calibration: fitting, the ECE, the checkpoint round trip and that consumers apply it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.model import ACENBVModel
from acevis.core.model.calibration import (
    QualityCalibration,
    expected_calibration_error,
    fit_isotonic,
    fit_platt,
)


def _overconfident(n=4000, seed=0):
    """Raw qualities whose true success probability is sigmoid(0.5 * logit - 1)."""
    rng = np.random.default_rng(seed)
    logit = rng.normal(1.5, 2.0, n)
    q = 1 / (1 + np.exp(-logit))
    y = (rng.uniform(size=n) < 1 / (1 + np.exp(-(0.5 * logit - 1.0)))).astype(float)
    return q, y


def test_platt_recovers_the_true_map_and_lowers_the_ece():
    q, y = _overconfident()
    cal = fit_platt(q, y)
    assert cal.a == pytest.approx(0.5, abs=0.08) and cal.b == pytest.approx(-1.0, abs=0.15)
    q2, y2 = _overconfident(seed=1)
    ece_raw, _ = expected_calibration_error(q2, y2)
    ece_cal, table = expected_calibration_error(cal.apply_numpy(q2), y2)
    assert ece_raw > 0.1 and ece_cal < 0.03
    assert sum(b["n"] for b in table) == len(q2)


def test_isotonic_is_monotone_and_calibrated():
    q, y = _overconfident()
    cal = fit_isotonic(q, y, min_per_knot=50)
    assert np.all(np.diff(cal.xs) >= 0) and np.all(np.diff(cal.ys) >= 0)
    q2, y2 = _overconfident(seed=2)
    assert expected_calibration_error(cal.apply_numpy(q2), y2)[0] < 0.04
    grid = cal.apply_numpy(np.linspace(0.01, 0.99, 50))
    assert np.all(np.diff(grid) >= -1e-12)


def test_ece_by_hand():
    ece, table = expected_calibration_error(np.array([0.05, 0.05, 0.95, 0.95]), np.array([0, 1, 1, 1]), bins=10)
    # bin 0: mean q 0.05, rate 0.5 -> 0.45 x 0.5; bin 9: 0.95 vs 1.0 -> 0.05 x 0.5
    assert ece == pytest.approx(0.5 * 0.45 + 0.5 * 0.05)
    assert [b["n"] for b in table] == [2, 2]


def test_bad_calibration_dicts_are_named():
    with pytest.raises(ValueError, match="method"):
        QualityCalibration.from_dict({"method": "temperature"})
    with pytest.raises(ValueError, match="knots"):
        QualityCalibration.from_dict({"method": "isotonic", "xs": [0.5], "ys": [0.5]})
    assert QualityCalibration.from_dict(None).is_identity


def test_checkpoint_round_trip_and_every_consumer_sees_calibrated_qualities(tmp_path):
    from acevis.core.imagine import ModelGraspDetector, imagine
    from acevis.core.model.checkpoint import CheckpointError, load_model, read_metadata, save_checkpoint
    from acevis.core.views import breyer_candidate_views
    from tests.conftest import observed_sphere

    torch.manual_seed(0)
    raw = ACENBVModel().eval()
    save_checkpoint(tmp_path / "raw.pt", raw)
    raw = load_model(tmp_path / "raw.pt")
    assert raw.calibration.is_identity
    cal = QualityCalibration("platt", a=0.5, b=-1.0)
    raw.calibration = cal
    save_checkpoint(tmp_path / "cal.pt", raw)
    raw.calibration = QualityCalibration()
    m = load_model(tmp_path / "cal.pt")
    assert m.calibration.method == "platt" and m.calibration.a == 0.5
    assert read_metadata(tmp_path / "cal.pt")["calibration"]["b"] == -1.0
    # the weights are the raw checkpoint's
    for k, v in raw.state_dict().items():
        assert torch.equal(v, m.state_dict()[k])

    bbox, intr, vol, T0 = observed_sphere()
    g = torch.Generator().manual_seed(1)
    gs_raw = ModelGraspDetector(model=raw, n_centres=64).detect(vol, bbox, T0[:3, 2], g)
    gs_cal = ModelGraspDetector(model=m, n_centres=64).detect(vol, bbox, T0[:3, 2], torch.Generator().manual_seed(1))
    np.testing.assert_allclose(gs_cal.qualities, cal.apply_numpy(gs_raw.qualities), atol=1e-5)
    views = breyer_candidate_views(bbox)
    a = imagine(raw, vol, bbox, views, intr, n_centres=32, depth_hw=None, generator=torch.Generator().manual_seed(2))
    b = imagine(m, vol, bbox, views, intr, n_centres=32, depth_hw=None, generator=torch.Generator().manual_seed(2))
    np.testing.assert_allclose(b.scores, cal.apply_numpy(a.scores), atol=1e-5)
    # a damaged calibration field is named
    obj = torch.load(tmp_path / "cal.pt", weights_only=True)
    obj["calibration"] = {"method": "bogus"}
    torch.save(obj, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="calibration"):
        load_model(tmp_path / "bad.pt")
