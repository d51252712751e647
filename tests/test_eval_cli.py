"""`acevis eval` on the command line: errors a user makes, resume through the CLI, the command saved."""

from __future__ import annotations

import json

import pytest

from acevis.cli import main

SRC = "test_eval_fixtures:SeededSource"


def test_unknown_policy_is_refused_with_suggestions(tmp_path, capsys):
    rc = main(["eval", "--policies", "top-veiw,breyer-ig", "--episodes", "2", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert rc == 2 and "unknown policy 'top-veiw'" in err and "top-view" in err
    assert not (tmp_path / "episodes.csv").exists()


@pytest.mark.parametrize("value,msg", [("0", "expected a whole number >= 1, got 0"),
                                       ("-3", "expected a whole number >= 1, got -3"),
                                       ("many", "expected a whole number >= 1, got 'many'")])
def test_bad_episode_count_is_refused(tmp_path, capsys, value, msg):
    with pytest.raises(SystemExit) as e:
        main(["eval", "--policies", "top-view", "--episodes", value, "--out", str(tmp_path)])
    assert e.value.code == 2 and msg in capsys.readouterr().err


def test_missing_policies_and_bad_policy_args(tmp_path, capsys):
    assert main(["eval", "--out", str(tmp_path)]) == 2
    assert "--policies is required" in capsys.readouterr().err
    assert main(["eval", "--policies", "top-view", "--policy-arg", "heigth=0.4", "--out", str(tmp_path)]) == 2
    assert "none of ['top-view'] has a parameter 'heigth'" in capsys.readouterr().err
    assert main(["eval", "--policies", "top-view", "--policy-arg", "fixed-traj.n_views=3", "--out",
                 str(tmp_path)]) == 2
    assert "not among the evaluated policies" in capsys.readouterr().err
    assert main(["eval", "--policies", "top-view", "--source", "nowhere:Thing", "--out", str(tmp_path)]) == 2
    assert "cannot import" in capsys.readouterr().err


def test_cli_resume_and_mismatch(tmp_path, capsys):
    base = ["eval", "--policies", "initial-view", "--episodes", "2", "--out", str(tmp_path), "--workers", "0",
            "--source", SRC, "--t-max", "2", "--no-progress"]
    assert main(base) == 0
    out = capsys.readouterr().out
    assert "| initial-view | 2 |" in out and "done: 2 new episodes" in out
    saved = json.loads((tmp_path / "config.json").read_text())
    cmd = saved["runs"][0]["command"]
    assert cmd.startswith("acevis eval --policies initial-view --episodes 2") and "--t-max 2" in cmd
    assert main(base) == 0 and "done: 0 new episodes (2 already there" in capsys.readouterr().out
    assert main(base[:-3] + ["--t-max", "3"]) == 2
    err = capsys.readouterr().err
    assert "different configuration" in err and "loop.t_max: 2 (existing) vs 3 (now)" in err
    assert main(base[:4] + ["3"] + base[5:] + ["--max-new", "0"]) == 0  # extend, but run nothing yet
    assert "1 still missing" in capsys.readouterr().out


def test_a_policy_without_its_checkpoint_is_refused_before_anything_runs(tmp_path, capsys):
    missing = tmp_path / "missing_no_nvs.pt"
    rc = main(["eval", "--policies", "top-view,ace-nbv-no-nvs", "--episodes", "2", "--out", str(tmp_path),
               "--source", SRC, "--workers", "0", "--policy-arg", f"ace-nbv-no-nvs.checkpoint={missing}"])
    err = capsys.readouterr().err
    assert rc == 2 and "policy 'ace-nbv-no-nvs' cannot be built" in err and "missing_no_nvs.pt" in err
    assert not (tmp_path / "episodes.csv").exists()


@pytest.mark.slow
def test_learned_policy_from_a_checkpoint_and_resume_refuses_another_checkpoint(tmp_path, capsys):
    import torch

    from acevis.core.model import ACENBVModel, ModelConfig, save_checkpoint
    from acevis.eval.store import read_rows

    ckpt = tmp_path / "random.pt"
    torch.manual_seed(0)
    digest = save_checkpoint(ckpt, ACENBVModel(ModelConfig()), meta={"note": "untrained, for tests"})
    out = tmp_path / "out"
    cmd = ["eval", "--policies", "ace-nbv", "--episodes", "1", "--out", str(out), "--workers", "0",
           "--source", SRC, "--t-max", "2", "--q-min", "0", "--no-progress",
           "--policy-arg", f"checkpoint={ckpt}", "--policy-arg", "n_centres=64", "--policy-arg", "imagine_depth=false"]
    assert main(cmd) == 0
    (row,) = read_rows(out / "episodes.csv")
    assert row["checkpoint_hash"] == digest and row["outcome"] != "error" and int(row["n_views"]) >= 1
    capsys.readouterr()
    torch.manual_seed(1)  # the same path, other weights: the folder's episodes no longer apply
    save_checkpoint(ckpt, ACENBVModel(ModelConfig()))
    assert main(cmd) == 2
    assert "policies.ace-nbv.checkpoint_hash" in capsys.readouterr().err


def test_workers_die_with_a_killed_evaluation(tmp_path):
    """SIGKILL of `acevis eval` (no chance to clean up) must not leave workers computing on."""
    import os
    import signal
    import subprocess
    import sys
    import time
    from pathlib import Path

    pids = tmp_path / "pids"
    pids.mkdir()
    env = dict(os.environ, ACEVIS_TEST_PID_DIR=str(pids),
               PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))
    parent = subprocess.Popen([sys.executable, "-c", "from acevis.cli import entrypoint; entrypoint()", "eval", "--policies", "top-view", "--episodes", "40",
                               "--out", str(tmp_path / "e"), "--source", "test_eval_fixtures:SlowPidSource",
                               "--workers", "2", "--no-progress"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    try:
        t0 = time.time()
        while len(list(pids.iterdir())) < 2 and time.time() - t0 < 120:
            time.sleep(0.1)
        workers = [int(p.name) for p in pids.iterdir()]
        assert len(workers) == 2, "the workers never started"
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)

        def alive(pid: int) -> bool:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                return False
            try:  # a zombie waiting for its (new) parent to reap it computes nothing
                return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
            except OSError:
                return False

        t0 = time.time()
        while any(alive(p) for p in workers) and time.time() - t0 < 15:
            time.sleep(0.2)
        assert not any(alive(p) for p in workers), "workers outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()


@pytest.mark.parametrize("argv, msg", [
    (["--t-max", "0"], "LoopConfig.t_max must be an integer >= 1"),
    (["--q-min", "nan"], "LoopConfig.q_min must be a finite number"),
    (["--tsdf-resolution", "0"], "LoopConfig.tsdf_resolution"),
    (["--policy-arg", "n_azimuth=-2"], "n_azimuth must be an integer >= 1"),
    (["--policy-arg", "n_azimuth=abc"], "n_azimuth"),
])
def test_bad_values_are_one_line_errors(tmp_path, capsys, argv, msg):
    rc = main(["eval", "--policies", "breyer-ig", "--episodes", "2", "--out", str(tmp_path / "e"), "--source", SRC,
               "--workers", "0", "--no-progress", *argv])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and msg in err and "Traceback" not in err and len(err.splitlines()) == 1, err


def test_out_that_is_a_file_is_a_one_line_error(tmp_path, capsys):
    f = tmp_path / "afile"
    f.write_text("keep me")
    for out in (f, f / "below"):
        rc = main(["eval", "--policies", "top-view", "--episodes", "1", "--out", str(out), "--source", SRC, "--workers", "0"])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and str(out) in err and len(err.splitlines()) == 1, err
    assert f.read_text() == "keep me"
    with pytest.raises(SystemExit) as e:  # argparse: one usage line, exit status 2
        main(["eval", "--policies", "top-view", "--episodes", "1", "--seed-base", "-3", "--out", str(tmp_path / "x")])
    assert e.value.code == 2 and "--seed-base" in (err := capsys.readouterr().err) and "-3" in err
