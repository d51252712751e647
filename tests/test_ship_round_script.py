"""scripts/ship_round.sh at a tiny scale: it needs the round's three checkpoints (a clear error
naming the missing one), skips a calibration whose checkpoint exists, and evaluates Table 1 and
the confirmatory pair with the round's calibrated checkpoints (each ablation policy with its own)."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "ship_round.sh"
WEIGHTS = ROOT / "acevis" / "core" / "model" / "weights"  # the shipped files stand in for a round's checkpoints
VARIANTS = ("ace_nbv", "ace_nbv_no_nvs", "ace_nbv_no_geo_ray")


def _ledger(ck: Path, rounds: int) -> None:
    """A ledger of rounds 0..rounds-1 for the three variants, as scripts/data_round.sh writes it
    (ship_round.sh reads only ``round`` and ``variant``)."""
    lines = [json.dumps({"round": r, "variant": v, "seeds": [200000 + 10 * r, 200009 + 10 * r], "steps": 2,
                         "init": "", "checkpoint": str(ck / f"{v}_r{r}.pt")})
             for r in range(rounds) for v in VARIANTS]
    (ck / "ledger.jsonl").write_text("\n".join(lines) + "\n")


def _run(tmp: Path, **extra: str) -> subprocess.CompletedProcess[str]:
    bin_dir = Path(sys.executable).parent
    env = {**os.environ, "CKPTS": str(tmp / "ck"), "OUT": str(tmp / "out"), "EPISODES": "1", "CONFIRM": "1",
           "JOBS": "1", "ACEVIS": str(bin_dir / "acevis"), "PY": sys.executable, **extra}
    return subprocess.run(["bash", str(SCRIPT)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
@pytest.mark.sim
def test_ship_round_evaluates_table1_with_the_rounds_calibrated_checkpoints(tmp_path):
    ck = tmp_path / "ck"
    ck.mkdir()
    _ledger(ck, rounds=2)  # rounds 0 and 1 of the three variants
    for v in VARIANTS[:2]:
        shutil.copy(WEIGHTS / f"{v}.pt", ck / f"{v}_r1.pt")
    missing = _run(tmp_path, ROUND="1")
    assert missing.returncode == 1 and "ace_nbv_no_geo_ray_r1.pt is missing" in missing.stderr

    for v in VARIANTS:  # calibrated ones in place: the calibration stage is skipped (tested in test_model_calibration)
        shutil.copy(WEIGHTS / f"{v}.pt", ck / f"{v}_r1.pt")
        shutil.copy(WEIGHTS / f"{v}.pt", ck / f"{v}_r1_calibrated.pt")  # the shipped files are calibrated
    res = _run(tmp_path)  # ROUND: the ledger's last full-model round (1)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert res.stdout.count("exists: skipped") == 3 and "round 1 shipped" in res.stdout

    table = tmp_path / "out" / "table1-r1"
    policies = json.loads((table / "config.json").read_text())["identity"]["policies"]
    assert list(policies) == ["initial-view", "top-view", "fixed-traj", "breyer-ig", "ace-nbv-no-geo-ray",
                              "ace-nbv-no-nvs", "ace-nbv", "giga-nbv"]
    want = {"ace-nbv-no-nvs": "ace_nbv_no_nvs", "ace-nbv-no-geo-ray": "ace_nbv_no_geo_ray"}
    for name, p in policies.items():
        assert p["config"]["checkpoint"] == str(ck / f"{want.get(name, 'ace_nbv')}_r1_calibrated.pt"), name
        assert p["config"]["detector"] == "model"
    with open(table / "table.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["policy"] for r in rows] == list(policies) and all(r["n"] == "1" for r in rows)
    confirm = json.loads((tmp_path / "out" / "confirm-r1" / "config.json").read_text())["identity"]
    assert list(confirm["policies"]) == ["top-view", "ace-nbv"] and confirm["seed_base"] == 1000800
