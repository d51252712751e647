"""Calibrate a checkpoint's grasp quality against physics: its output becomes a success probability.

On held-out SAPIEN scenes the model detector proposes grasps from 1-3 fused noisy views, and the
best grasp (the one the loop executes) is tried with the floating hand and with the Panda arm.
A Platt map from the raw quality and the grasp view's tilt (or an isotonic map of the raw quality)
to the arm's success is fitted on half the scenes
and measured on the other half (ECE, log loss, reliability diagram), then refitted on all and
stored in the checkpoint; every consumer (detector, planner, web app, acevis.core.imagine) then
uses it. Samples are appended to OUT/samples.csv per scene: rerun the same command to resume.

examples:
  acevis calibrate --scenes 300 --out runs/calib                   # report only, shipped checkpoint
  acevis calibrate --checkpoint runs/ace/best.pt --scenes 400 --out runs/calib --write runs/ace/calibrated.pt
"""

from __future__ import annotations

import argparse
import json
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    from acevis.config import add_config_arguments
    from acevis.train.calibrate import CalibrateConfig

    p.add_argument("--checkpoint", default=None, help="checkpoint to calibrate (default: the shipped ace_nbv.pt)")
    p.add_argument("--out", required=True, help="folder for samples.csv, calibration.json, reliability.png")
    p.add_argument("--write", default=None, metavar="PATH",
                   help="write the calibrated checkpoint here (may be the input file itself; its .sha256 is updated)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_config_arguments(p, CalibrateConfig, title="calibration")


def main(args: argparse.Namespace) -> int:
    from acevis.config import config_from_args
    from acevis.core.model.checkpoint import CheckpointError
    from acevis.train.calibrate import CalibrateConfig, run_calibration

    cfg = config_from_args(CalibrateConfig, args)
    from acevis.config import prepare_out_dir

    prepare_out_dir(args.out)  # a file or an unwritable path: one line before any work
    try:
        rep = run_calibration(args.checkpoint, cfg, args.out, args.write, show_progress=not args.quiet)
    except (ValueError, CheckpointError) as e:  # too few samples, a foreign samples.csv, a bad checkpoint
        print(f"acevis calibrate: error: {e} (the samples so far are kept in {args.out}/samples.csv)", file=sys.stderr)
        return 2
    short = {k: v for k, v in rep.items() if not k.startswith("reliability") and k != "config"}
    print(json.dumps(short, indent=1))
    print(f"calibrate: {rep['samples']} executed grasps on {rep['scenes']} scenes, arm success {rep['success_rate']:.1%}; "
          f"held-out ECE {rep['test_ece_raw']:.3f} raw -> {rep['test_ece_calibrated']:.3f} calibrated ({rep['method']})"
          + (f"; wrote {rep['written_to']}" if rep.get("written_to") else ""))
    if "cv_ece_calibrated" in rep:
        lo, hi = rep["cv_ece_calibrated_ci95"]
        print(f"  cross-validated ({rep['cv_folds']} folds by scene, all {rep['samples']} grasps): ECE {rep['cv_ece_raw']:.3f} "
              f"raw -> {rep['cv_ece_calibrated']:.3f} [{lo:.3f}, {hi:.3f}] calibrated; a perfectly calibrated model "
              f"would show {rep['cv_ece_perfectly_calibrated_mean']:.3f} on as many grasps "
              f"(95 % of draws below {rep['cv_ece_perfectly_calibrated_p95']:.3f})")
    for b in rep.get("by_view_test", []):
        print(f"  grasp view {b['tilt_deg']:4.0f} deg from straight down: n {b['n']:4d}, success {b['success']:.1%}, "
              f"mean q {b['mean_q_calibrated']:.3f} (without the view term {b['mean_q_without_view_term']:.3f})")
    return 0
