"""The grasp decoder's inference precision: bf16 gives the fp32 answers within a bound, is chosen
from ACEVIS_PRECISION, is recorded, and never touches training."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from acevis.core.model import load_model
from acevis.core.model.precision import PRECISION_ENV, native_bf16, resolve_precision, set_inference_precision


@pytest.fixture(scope="module")
def scene():
    from acevis.bench.model import _scene
    from acevis.core.views import breyer_candidate_views

    bbox, intr, vol = _scene()
    centres = bbox.lo + np.random.default_rng(1).uniform(0, 1, (256, 3)) * bbox.size
    return bbox, intr, vol, breyer_candidate_views(bbox), centres


def _imagine(model, scene):
    from acevis.core.imagine import imagine

    bbox, intr, vol, views, centres = scene
    with torch.no_grad():
        return imagine(model, vol, bbox, views, intr, depth_hw=None, centres=centres)


def test_bf16_qualities_angles_widths_match_fp32_on_the_shipped_model(scene):
    a = _imagine(load_model(precision="fp32"), scene)
    m = load_model(precision="bf16")
    assert m.grasp_decoder.inference_dtype == torch.bfloat16 and m.inference_precision == "bf16"
    b = _imagine(m, scene)
    dq = np.abs(a.qualities - b.qualities)
    assert dq.max() < 0.01 and dq.mean() < 0.002, (dq.max(), dq.mean())
    assert not np.array_equal(a.qualities, b.qualities)  # bf16 really ran
    assert int(np.argmax(a.scores)) == int(np.argmax(b.scores))  # the same next view
    assert (a.qualities.argmax(1) == b.qualities.argmax(1)).mean() >= 0.9  # the same best grasp per view
    dang = np.abs(np.angle(np.exp(2j * (a.angles - b.angles)))) / 2
    assert np.degrees(dang).max() < 2.0 and np.abs(a.widths - b.widths).max() < 1e-3


def test_training_ignores_the_inference_dtype():
    m = load_model(precision="bf16")
    m.train()
    pl = torch.randn(1, 3, m.cfg.feat_dim, m.cfg.resolution, m.cfg.resolution)
    c = torch.rand(1, 8, 3) - 0.5
    v = torch.nn.functional.normalize(torch.randn(1, 8, 3), dim=-1)
    out = m.grasp_decoder(pl, c, v)
    assert out["q_logit"].dtype == torch.float32 and out["q_logit"].requires_grad
    set_inference_precision(m, "fp32")
    ref = m.grasp_decoder(pl, c, v)
    assert torch.equal(out["q_logit"], ref["q_logit"])  # autograd path is fp32 whatever the setting


def test_env_variable_chooses_and_bad_values_name_it(monkeypatch):
    monkeypatch.setenv(PRECISION_ENV, "fp32")
    assert resolve_precision() == "fp32" and load_model().inference_precision == "fp32"
    monkeypatch.setenv(PRECISION_ENV, "BF16")
    assert resolve_precision() == "bf16"
    monkeypatch.setenv(PRECISION_ENV, "auto")
    assert resolve_precision() == ("bf16" if native_bf16() else "fp32")
    assert resolve_precision("auto", "meta") == "fp32"  # auto is bf16 on CPUs only
    monkeypatch.setenv(PRECISION_ENV, "fp16")
    with pytest.raises(ValueError, match=r"ACEVIS_PRECISION='fp16': must be one of auto, fp32, bf16"):
        resolve_precision()
    with pytest.raises(ValueError, match=r"precision 'half'"):
        resolve_precision("half")


def test_provenance_and_episode_versions_name_the_precision(monkeypatch):
    from acevis.provenance import provenance

    monkeypatch.setenv(PRECISION_ENV, "fp32")
    assert provenance()["inference_precision"] == "fp32"
    monkeypatch.setenv(PRECISION_ENV, "bf16")
    assert provenance()["inference_precision"] == "bf16"
