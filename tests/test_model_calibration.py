"""Grasp-quality calibration: fitting, the ECE, the checkpoint round trip and that consumers apply it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.model import ACENBVModel
from acevis.core.model.calibration import QualityCalibration, fit_isotonic, fit_platt
from acevis.core.reliability import ece_interval, ece_noise_floor, ece_weighted, expected_calibration_error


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


def test_weighted_ece_equals_the_ece_of_the_repeated_samples():
    q, y = _overconfident(n=300)
    w = np.random.default_rng(3).integers(0, 4, size=(2, 300))
    for row in w:
        rep = np.repeat(np.arange(300), row)
        assert ece_weighted(q, y, row)[0] == pytest.approx(expected_calibration_error(q[rep], y[rep])[0], abs=1e-12)
    assert ece_weighted(q, y, np.ones(300))[0] == pytest.approx(expected_calibration_error(q, y)[0], abs=1e-12)


def test_the_noise_floor_is_what_perfect_calibration_shows_and_shrinks_with_more_samples():
    rng = np.random.default_rng(4)
    q = rng.uniform(0.3, 0.95, 4000)
    y = (rng.uniform(size=4000) < q).astype(float)  # perfectly calibrated
    mean_small, p95_small = ece_noise_floor(q[:400])
    mean_big, _ = ece_noise_floor(q)
    assert mean_big < 0.6 * mean_small  # ~ 1 / sqrt(N)
    assert expected_calibration_error(q[:400], y[:400])[0] < p95_small
    assert expected_calibration_error(np.clip(q[:400] + 0.1, 0, 1), y[:400])[0] > p95_small  # 10 points off: seen


def test_the_scene_bootstrap_interval_covers_the_ece_and_widens_when_a_scenes_grasps_go_together():
    q, y = _overconfident(n=1200)
    cal = fit_platt(q, y).apply_numpy(q)
    lo, hi = ece_interval(cal, y, np.arange(1200))
    assert lo <= expected_calibration_error(cal, y)[0] <= hi
    scene = np.arange(1200) // 20
    y_scene = y[scene * 20]  # every grasp of a scene shares its first grasp's outcome
    lo_s, hi_s = ece_interval(cal, y_scene, scene)
    lo_i, hi_i = ece_interval(cal, y_scene, np.arange(1200))  # the same data wrongly taken as independent
    assert hi_s - lo_s > 1.5 * (hi_i - lo_i)


def test_cross_validated_qualities_come_from_maps_fitted_without_their_scenes():
    from acevis.train.calibrate import crossval_qualities

    q, y = _overconfident(n=1000)
    seed = np.arange(1000) // 4 + 500000
    tilt = np.radians(np.random.default_rng(5).choice([0.0, 15.0, 30.0], 1000))
    cv = crossval_qualities(q, y, seed, "platt", tilt)
    m = seed % 5 == 2
    held = fit_platt(q[~m], y[~m], tilt[~m]).apply_numpy(q[m], tilt[m])
    assert np.allclose(cv[m], held) and not np.allclose(cv[m], fit_platt(q, y, tilt).apply_numpy(q[m], tilt[m]))
    assert expected_calibration_error(cv, y)[0] < ece_noise_floor(cv)[1]  # the true map is Platt: at the floor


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
    from conftest import observed_sphere

    from acevis.core.imagine import ModelGraspDetector, imagine
    from acevis.core.model.checkpoint import CheckpointError, load_model, read_metadata, save_checkpoint
    from acevis.core.views import breyer_candidate_views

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


def _view_dependent(n=6000, seed=0):
    """Raw qualities whose success probability is sigmoid(0.8 * logit + 0.5 - 2 * tilt): the same
    raw quality is worth less on a tilted view."""
    rng = np.random.default_rng(seed)
    logit = rng.normal(1.0, 1.5, n)
    tilt = np.radians(rng.choice([0.0, 15.0, 30.0], n))
    y = (rng.uniform(size=n) < 1 / (1 + np.exp(-(0.8 * logit + 0.5 - 2.0 * tilt)))).astype(float)
    return 1 / (1 + np.exp(-logit)), y, tilt


def test_platt_with_the_view_term_recovers_it_and_calibrates_every_view():
    q, y, tilt = _view_dependent()
    cal = fit_platt(q, y, tilt)
    assert cal.a == pytest.approx(0.8, abs=0.1) and cal.b == pytest.approx(0.5, abs=0.15)
    assert cal.c == pytest.approx(-2.0, abs=0.35) and cal.has_view_term
    plain = fit_platt(q, y)
    assert plain.c == 0.0 and not plain.has_view_term
    q2, y2, t2 = _view_dependent(seed=1)
    for d in (0.0, 30.0):  # per view: the view term's mean matches the success rate, the plain map's does not
        m = np.isclose(t2, np.radians(d))
        assert abs(cal.apply_numpy(q2[m], t2[m]).mean() - y2[m].mean()) < 0.03
    top, tilted = np.isclose(t2, 0.0), np.isclose(t2, np.radians(30.0))
    err_plain = [plain.apply_numpy(q2[m]).mean() - y2[m].mean() for m in (top, tilted)]
    assert err_plain[0] < -0.04 and err_plain[1] > 0.04  # under-confident top-down, over-confident tilted
    with pytest.raises(ValueError, match="view term"):
        cal.apply_numpy(q2)


def test_the_view_term_follows_the_grasp_view_through_the_model_and_the_checkpoint(tmp_path):
    from acevis.core.model.calibration import view_tilt
    from acevis.core.model.checkpoint import load_model, save_checkpoint

    v = torch.tensor([[0.0, 0.0, -1.0], [0.0, np.sin(np.pi / 6), -np.cos(np.pi / 6)], [1.0, 0.0, 0.0]], dtype=torch.float32)
    np.testing.assert_allclose(view_tilt(v).numpy(), [0.0, np.pi / 6, np.pi / 2], atol=1e-6)
    torch.manual_seed(0)
    m = ACENBVModel().eval()
    m.calibration = QualityCalibration("platt", a=0.7, b=0.2, c=-1.5)
    save_checkpoint(tmp_path / "view.pt", m)
    m = load_model(tmp_path / "view.pt")
    assert m.calibration.c == -1.5
    planes = m.encode(torch.rand(1, 1, 40, 40, 40) * 2 - 1)
    centres = torch.rand(1, 6, 3) - 0.5
    views = v[:2].repeat(3, 1)[None]  # alternately top-down and 30 degrees
    with torch.no_grad():
        out = m.predict_grasps(planes, centres, views)
    expect = torch.sigmoid(0.7 * out["q_logit"] + 0.2 - 1.5 * view_tilt(views))
    torch.testing.assert_close(out["quality"], expect)
    assert not torch.allclose(out["quality"], torch.sigmoid(0.7 * out["q_logit"] + 0.2))


def test_the_quadratic_view_term_calibrates_each_ring_where_a_linear_one_cannot():
    """Success that falls fast from 0 to 30 deg and slowly beyond (as the round-1 model's does):
    a linear view term is wrong at both ends, the quadratic one (calibrate's default) is right on
    every ring; an older map without ``c2`` reads back as linear."""
    rng = np.random.default_rng(7)
    n = 12000
    logit = rng.normal(1.0, 1.5, n)
    tilt = np.radians(rng.choice([0.0, 15.0, 30.0, 45.0, 60.0], n))
    true_z = 0.8 * logit + 0.5 - 3.0 * tilt + 2.0 * tilt**2
    y = (rng.uniform(size=n) < 1 / (1 + np.exp(-true_z))).astype(float)
    q = 1 / (1 + np.exp(-logit))
    quad = fit_platt(q, y, tilt, view_order=2)
    lin = fit_platt(q, y, tilt, view_order=1)
    assert quad.c == pytest.approx(-3.0, abs=0.5) and quad.c2 == pytest.approx(2.0, abs=0.6) and lin.c2 == 0.0
    bias = {}
    for d in (0.0, 15.0, 30.0, 45.0, 60.0):
        m = np.isclose(tilt, np.radians(d))
        bias[d] = {k: abs(c.apply_numpy(q[m], tilt[m]).mean() - y[m].mean()) for k, c in (("quad", quad), ("lin", lin))}
    assert max(b["quad"] for b in bias.values()) < 0.02
    assert max(b["lin"] for b in bias.values()) > 0.03
    back = QualityCalibration.from_dict(quad.to_dict())
    assert back.c2 == quad.c2 and back.has_view_term
    old = quad.to_dict()
    old.pop("c2")
    assert QualityCalibration.from_dict(old).c2 == 0.0
    with pytest.raises(ValueError, match="view_order"):
        fit_platt(q, y, tilt, view_order=3)


def test_fit_report_tabulates_both_maps_per_view():
    from acevis.train.calibrate import CalibrateConfig, fit_report, sample_tilts

    q, y, tilt = _view_dependent(n=3000, seed=3)
    rows = [{"seed": i // 4, "set": i % 4, "n_views": 2, "view_tilt_deg": f"{np.degrees(t):.2f}", "raw_quality": f"{qq:.6f}",
             "hand_success": int(s), "hand_reason": "", "arm_success": int(s), "arm_outcome": ""}
            for i, (qq, s, t) in enumerate(zip(q, y, tilt, strict=True))]
    cal, rep = fit_report(rows, CalibrateConfig(view_order=1))
    assert rep["view_term"] and cal.c < -1.0 and rep["view_term_c_per_rad"] == cal.c and cal.c2 == 0.0
    assert rep["test_log_loss_calibrated"] < rep["test_log_loss_calibrated_without_view_term"]
    views = {b["tilt_deg"]: b for b in rep["by_view_test"]}
    assert set(views) == {0.0, 15.0, 30.0} and sum(b["n"] for b in views.values()) == rep["test_samples"]
    for b in views.values():
        assert abs(b["mean_q_calibrated"] - b["success"]) < 0.05
    assert views[0.0]["mean_q_without_view_term"] < views[0.0]["success"] - 0.03
    # samples without the tilt column (collected before the view term): the plain map
    for r in rows:
        r.pop("view_tilt_deg")
    assert sample_tilts(rows) is None
    cal2, rep2 = fit_report(rows, CalibrateConfig())
    assert cal2.c == 0.0 and not rep2["view_term"] and "by_view_test" not in rep2


def test_observation_sets_end_on_every_ring():
    from acevis.core.geometry import Bbox
    from acevis.core.views import breyer_candidate_views
    from acevis.train.calibrate import CalibrateConfig, _sets, view_tilt_deg

    bbox = Bbox(np.array([0.4, -0.05, 0.0]), np.array([0.5, 0.05, 0.1]))
    rings = [breyer_candidate_views(bbox, polar_deg=(p,)) for p in (0.0, 15.0, 30.0)]
    T0 = breyer_candidate_views(bbox, polar_deg=(30.0,), n_azimuth=1)[0]
    cfg = CalibrateConfig(observation_sets=600)
    sets = _sets(np.random.default_rng(0), T0, rings, cfg)
    assert all(np.array_equal(s[0], T0) and 1 <= len(s) <= cfg.max_views for s in sets)
    multi = [s for s in sets if len(s) > 1]
    last = np.round([view_tilt_deg(s[-1]) for s in multi])
    shares = [np.mean(last == d) for d in (0.0, 15.0, 30.0)]
    assert all(0.25 < sh < 0.42 for sh in shares), shares  # each ring ends about a third of the sets
    assert all(len({tuple(T.ravel()) for T in s[1:]}) == len(s) - 1 for s in multi)  # distinct views


@pytest.mark.sim
@pytest.mark.slow
def test_collect_writes_every_column_resumes_and_refuses_an_old_layout(tmp_path, capsys):
    """``acevis calibrate``'s collection on one SAPIEN scene: one row per executed grasp with the
    grasp view's tilt, physics outcomes of the hand and the arm; a rerun collects nothing more; a
    samples.csv of another layout with scenes still to collect is refused naming the file."""
    import csv

    from acevis.core.records import GraspOutcome
    from acevis.train.calibrate import FIELDS, CalibrateConfig, collect

    torch.manual_seed(0)
    model = ACENBVModel().eval()
    cfg = CalibrateConfig(scenes=1, seed=500000, observation_sets=3, n_centres=64, centre_sampling="surface")
    rows = collect(model, cfg, tmp_path / "c", show_progress=False)
    with open(tmp_path / "c" / "samples.csv", newline="") as f:
        assert tuple(next(csv.reader(f))) == FIELDS
    assert 1 <= len(rows) <= 3 and all(int(r["seed"]) == 500000 for r in rows)
    for r in rows:
        tilt = float(r["view_tilt_deg"])
        assert any(abs(tilt - d) < 2.0 for d in (*cfg.polar_deg, 30.0)), tilt  # a ring's or the initial view's (30 deg)
        assert r["hand_success"] in ("0", "1", 0, 1) and r["arm_outcome"] in {o.value for o in GraspOutcome}
        assert 0.0 <= float(r["raw_quality"]) <= 1.0
    assert model.calibration.is_identity  # restored after collecting raw qualities
    again = collect(model, cfg, tmp_path / "c", show_progress=False)
    def key(r):
        return str(r["seed"]), str(r["set"]), r["raw_quality"]

    assert [key(r) for r in again] == [key(r) for r in rows]
    # the command on these few samples: one line naming the problem, the samples kept
    from acevis.cli import main as cli_main
    from acevis.core.model.checkpoint import save_checkpoint

    save_checkpoint(tmp_path / "m.pt", model)
    before = (tmp_path / "c" / "samples.csv").read_text()
    assert cli_main(["calibrate", "--checkpoint", str(tmp_path / "m.pt"), "--scenes", "1", "--seed", "500000",
                     "--observation-sets", "3", "--n-centres", "64", "--centre-sampling", "surface",
                     "--out", str(tmp_path / "c"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "too few to fit a calibration" in err[0] and "samples.csv" in err[0]
    assert (tmp_path / "c" / "samples.csv").read_text() == before
    old = tmp_path / "old"
    old.mkdir()
    (old / "samples.csv").write_text("seed,set,n_views,raw_quality\n")
    with pytest.raises(ValueError, match="samples.csv has the columns"):
        collect(model, cfg, old, show_progress=False)
