"""scripts/data_round.sh at a tiny scale: a full-model round, then an ablation through the same
round (same seeds, steps and data, its own architecture), a finished round is a no-op, and an
ablation cannot run ahead of the full model's rounds."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from acevis.core.model.checkpoint import read_metadata

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "data_round.sh"


def _env(tmp: Path, **extra: str) -> dict[str, str]:
    bin_dir = Path(sys.executable).parent
    return {**os.environ, "OUT": str(tmp / "ck"), "DATA": str(tmp / "data"), "RUNS": str(tmp / "runs"),
            "SCENES": "2", "STEPS": "2", "JOBS": "1", "THREADS": "1", "ACEVIS": str(bin_dir / "acevis"),
            "PY": sys.executable, **extra}


def _round(tmp: Path, **extra: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["bash", str(SCRIPT)], env=_env(tmp, **extra), cwd=ROOT, capture_output=True, text=True,
                          timeout=900)


def _ledger(tmp: Path) -> list[dict]:
    return [json.loads(line) for line in (tmp / "ck" / "ledger.jsonl").read_text().splitlines() if line.strip()]


@pytest.mark.slow
@pytest.mark.sim
def test_ablation_rounds_follow_the_full_models_seeds_and_finished_rounds_are_no_ops(tmp_path):
    early = _round(tmp_path, VARIANT="ace_nbv_no_nvs")
    assert early.returncode == 1 and "full model's round 0" in early.stderr

    full = _round(tmp_path)
    assert full.returncode == 0, full.stdout[-2000:] + full.stderr[-2000:]
    shards = sorted((tmp_path / "data" / "r0").glob("shard_*.npz"))
    digests = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in shards}
    assert shards

    ablation = _round(tmp_path, VARIANT="ace_nbv_no_nvs", SCENES="7", STEPS="9")  # the full round's values win
    assert ablation.returncode == 0, ablation.stdout[-2000:] + ablation.stderr[-2000:]
    ledger = _ledger(tmp_path)
    assert [(d["round"], d["variant"]) for d in ledger] == [(0, "ace_nbv"), (0, "ace_nbv_no_nvs")]
    assert ledger[1]["seeds"] == ledger[0]["seeds"] == [200000, 200001]
    assert ledger[1]["steps"] == ledger[0]["steps"] == 2 and ledger[1]["data_hash"] == ledger[0]["data_hash"]
    assert ledger[1]["init"].endswith("weights/ace_nbv_no_nvs.pt")
    assert {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in shards} == digests  # data reused, not redone

    ck = tmp_path / "ck" / "ace_nbv_no_nvs_r0.pt"
    cfg = read_metadata(ck)["config"]
    assert cfg["use_nvs"] is False and cfg["use_geo_ray"] is True
    assert read_metadata(tmp_path / "ck" / "ace_nbv_r0.pt")["config"]["use_nvs"] is True
    sha = (tmp_path / "ck" / "ace_nbv_no_nvs_r0.pt.sha256").read_text().split()[0]
    assert sha == hashlib.sha256(ck.read_bytes()).hexdigest()

    again = _round(tmp_path, VARIANT="ace_nbv_no_nvs", ROUND="0")
    assert again.returncode == 0 and "nothing to do" in again.stdout
    assert len(_ledger(tmp_path)) == 2
    ahead = _round(tmp_path, VARIANT="ace_nbv_no_nvs")
    assert ahead.returncode == 1 and "full model's round 1" in ahead.stderr
    bad = _round(tmp_path, VARIANT="ace_nbv_tiny")
    assert bad.returncode == 2 and "ace_nbv_tiny" in bad.stderr
