"""scripts/reproduce_table1.sh at a tiny scale: every stage's output read back, a kill mid-stage
takes the children with it, and a rerun after completion changes nothing."""

from __future__ import annotations

import csv
import hashlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from acevis.core.model.checkpoint import read_metadata

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "reproduce_table1.sh"
POLICIES = ["initial-view", "top-view", "fixed-traj", "breyer-ig", "ace-nbv-no-geo-ray", "ace-nbv-no-nvs", "ace-nbv",
            "giga-nbv"]


def _env(tmp: Path) -> dict[str, str]:
    acevis = Path(sys.executable).with_name("acevis")
    return {**os.environ, "OUT": str(tmp / "out"), "DATA": str(tmp / "data"), "SCENES": "2", "STEPS": "2",
            "CAL_SCENES": "10", "EPISODES": "1", "JOBS": "2", "ACEVIS": str(acevis)}


def _ours(tmp: Path) -> list[str]:
    """Command lines of live processes that work on ``tmp``."""
    out = subprocess.run(["ps", "-ww", "-eo", "stat=,args="], capture_output=True, text=True).stdout.splitlines()
    return [line for line in out if str(tmp) in line and not line.lstrip().startswith("Z")]


def _digest(p: Path) -> str:
    return hashlib.sha256(p.read_bytes()).hexdigest()


@pytest.mark.slow
@pytest.mark.sim
def test_reproduce_script_runs_every_stage_resumes_and_dies_with_its_children(tmp_path):
    env = _env(tmp_path)
    # killed during data generation: nothing of it keeps running
    log = (tmp_path / "killed.log").open("w")
    proc = subprocess.Popen(["bash", str(SCRIPT)], env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any("acevis datagen" in c for c in _ours(tmp_path)):
        time.sleep(0.5)
    assert any("acevis datagen" in c for c in _ours(tmp_path)), "datagen never started"
    time.sleep(3)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=60)
    deadline = time.time() + 30  # the children's exit is an event: poll for it (they get SIGTERM with the group)
    while time.time() < deadline and _ours(tmp_path):
        time.sleep(0.2)
    assert _ours(tmp_path) == []
    # run to the end
    done = subprocess.run(["bash", str(SCRIPT)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=1500)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    out = tmp_path / "out"
    assert len(list((tmp_path / "data").glob("shard_*.npz"))) == 1
    for v, flag in (("full", None), ("no-geo-ray", "use_geo_ray"), ("no-nvs", "use_nvs")):
        ck = read_metadata(out / f"{v}.pt")  # config, meta, calibration (weights_only, hashes checked)
        assert ck["meta"]["step"] == 2 and ck["meta"]["train_config"]["init_from"].endswith(".pt")
        assert flag is None or ck["config"][flag] is False
        assert ck["calibration"]["method"] == "platt" and ck["calibration"]["info"]["scenes"] == 10
    with open(out / "table1" / "episodes.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert sorted(r["policy"] for r in rows) == sorted(POLICIES)
    by = {r["policy"]: r for r in rows}
    full_hash = _digest(out / "full.pt")
    assert by["ace-nbv"]["checkpoint_hash"] == full_hash == by["top-view"]["checkpoint_hash"]  # one detector
    assert by["ace-nbv-no-nvs"]["checkpoint_hash"] == _digest(out / "no-nvs.pt")
    table = (out / "table1" / "table.md").read_text()
    assert all(f"| {p} | 1 |" in table for p in POLICIES)
    # a rerun of the finished pipeline changes nothing
    before = {p: _digest(p) for p in (out / "table1" / "episodes.csv", out / "full.pt", out / "train_full" / "metrics.jsonl")}
    again = subprocess.run(["bash", str(SCRIPT)], env=env, cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert {p: _digest(p) for p in before} == before
    assert "0 new episodes (8 already there" in again.stdout
