"""Checkpoints round-trip; a corrupt, tampered or mismatched file gives a clear error naming it."""

from __future__ import annotations

import io

import pytest
import torch

from acevis.core.model import (
    ACENBVModel,
    CheckpointError,
    ModelConfig,
    checkpoint_hash,
    load_model,
    save_checkpoint,
)
from acevis.core.model.checkpoint import DEFAULT_CHECKPOINT, load_checkpoint


def small_model(seed: int = 0, **kw) -> ACENBVModel:
    torch.manual_seed(seed)
    return ACENBVModel(ModelConfig(grasp_hidden=32, sdf_hidden=16, **kw))


def _outputs(m: ACENBVModel) -> torch.Tensor:
    torch.manual_seed(5)
    g = torch.rand(1, 1, 40, 40, 40)
    c = torch.rand(1, 16, 3) - 0.5
    v = torch.nn.functional.normalize(torch.randn(1, 16, 3), dim=-1)
    with torch.no_grad():
        planes = m.encode(g)
        out = m.predict_grasps(planes, c, v)
        sdf = m.sdf(planes, c)
    return torch.cat([out["q_logit"], out["rot"].reshape(1, -1), out["width"], sdf], 1)


def test_round_trip(tmp_path):
    m = small_model(use_geo_ray=False)
    p = tmp_path / "m.pt"
    digest = save_checkpoint(p, m, meta={"data_hash": "abc", "metrics": {"auc": 0.5}})
    loaded = load_model(p, precision="fp32")
    assert loaded.cfg == m.cfg and not loaded.cfg.use_geo_ray
    torch.testing.assert_close(_outputs(loaded), _outputs(m.eval()))
    assert loaded.checkpoint_hash == digest == checkpoint_hash(p)
    assert loaded.checkpoint_meta["data_hash"] == "abc"
    assert (tmp_path / "m.pt.sha256").read_text().split()[0] == digest


def test_truncated_file_names_the_file(tmp_path):
    p = tmp_path / "broken.pt"
    save_checkpoint(p, small_model(), write_sidecar=False)
    p.write_bytes(p.read_bytes()[:5000])
    with pytest.raises(CheckpointError, match=r"broken\.pt.*cannot be read"):
        load_model(p)


def test_sidecar_mismatch(tmp_path):
    p = tmp_path / "m.pt"
    save_checkpoint(p, small_model())
    save_checkpoint(tmp_path / "other.pt", small_model(seed=3), write_sidecar=False)
    p.write_bytes((tmp_path / "other.pt").read_bytes())  # replaced, sidecar left behind
    with pytest.raises(CheckpointError, match=r"m\.pt: SHA-256 .* does not match m\.pt\.sha256"):
        load_model(p)


def test_tampered_weights(tmp_path):
    p = tmp_path / "t.pt"
    save_checkpoint(p, small_model(), write_sidecar=False)
    obj = torch.load(p, weights_only=True)
    obj["state_dict"]["grasp_decoder.fc_in.weight"][0, 0] += 1.0
    buf = io.BytesIO()
    torch.save(obj, buf)
    p.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match=r"t\.pt: weights hash"):
        load_model(p)


def test_config_weights_mismatch_names_tensors(tmp_path):
    p = tmp_path / "mm.pt"
    save_checkpoint(p, small_model(), write_sidecar=False)
    obj = torch.load(p, weights_only=True)
    obj["config"]["grasp_hidden"] = 48  # config says one thing, weights another
    buf = io.BytesIO()
    torch.save(obj, buf)
    p.write_bytes(buf.getvalue())
    with pytest.raises(CheckpointError, match=r"mm\.pt: weights do not match its config .*shape mismatch.*grasp_decoder\.blocks0\.0\.weight: file \(32, 32\) vs model \(48, 48\)"):
        load_model(p)


def test_not_a_checkpoint(tmp_path):
    p = tmp_path / "x.pt"
    torch.save({"hello": 1}, p)
    with pytest.raises(CheckpointError, match=r"x\.pt: format"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="no such file"):
        load_model(tmp_path / "missing.pt")


def test_shipped_checkpoint_loads_and_matches_its_hash():
    assert DEFAULT_CHECKPOINT.is_file(), f"the shipped checkpoint {DEFAULT_CHECKPOINT} is missing"
    m = load_model()
    assert m.checkpoint_hash == checkpoint_hash()
    meta = m.checkpoint_meta
    assert meta.get("data_hash") and meta.get("metrics")
    assert DEFAULT_CHECKPOINT.stat().st_size < 20e6


def test_a_changed_calibration_is_caught_by_the_content_digest(tmp_path):
    """Since content_sha256: the Platt slope halved inside a file (no sidecar to catch the file) is refused."""
    import torch

    from acevis.core.model import ACENBVModel, ModelConfig, save_checkpoint
    from acevis.core.model.calibration import QualityCalibration
    from acevis.core.model.checkpoint import CheckpointError, load_checkpoint

    m = ACENBVModel(ModelConfig(feat_dim=4, unet_base=4, unet_depth=2, grasp_hidden=8, grasp_blocks=1, use_nvs=False))
    m.calibration = QualityCalibration(method="platt", a=1.448, b=-0.2)
    path = tmp_path / "c.pt"
    save_checkpoint(path, m, write_sidecar=False)
    assert load_checkpoint(path)["calibration"]["a"] == 1.448
    obj = torch.load(path, weights_only=True)
    obj["calibration"]["a"] = 0.724
    torch.save(obj, path)
    with pytest.raises(CheckpointError, match="content hash"):
        load_checkpoint(path)
