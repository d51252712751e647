"""Where each policy looked: the tilt of every view taken, read back from an evaluation's recordings.

    acevis eval --preset table1 --policies breyer-ig,ace-nbv --episodes 40 --log all --out runs/views
    python scripts/views_taken.py runs/views

Prints, per policy, how often the last view (whose direction the learned detector's grasps
approach along) was top-down (< 7.5 deg from straight down), on the 15 deg ring or tilted
further, and how often the second view was the top-down one.
"""

from __future__ import annotations

import argparse
import collections
from pathlib import Path

import numpy as np

import acevis.record as record


def view_tilt_deg(T_world_cam: np.ndarray) -> float:
    """Angle (degrees) between the camera's optical axis (+z, OpenCV) and straight down."""
    z = np.asarray(T_world_cam, dtype=np.float64)[:3, 2]
    return float(np.degrees(np.arccos(np.clip(-z[2] / np.linalg.norm(z), -1.0, 1.0))))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("eval_dir", type=Path, help="an `acevis eval --log all` output folder")
    args = ap.parse_args()
    files = sorted(args.eval_dir.glob("episodes/*/episode.mcap"))
    if not files:
        raise SystemExit(f"views_taken: no recordings under {args.eval_dir}/episodes/ (run acevis eval with --log all)")
    tilts: dict[str, list[list[float]]] = collections.defaultdict(list)
    for f in files:
        ep = record.open(f)
        tilts[ep.start.policy].append([view_tilt_deg(s.observation.T_world_cam) for s in ep.steps])
    print("| policy | episodes | last view top-down | last view 7.5-22.5 deg | last view >= 22.5 deg | second view top-down |")
    print("|---|---:|---:|---:|---:|---:|")
    for policy, eps in tilts.items():
        last = np.array([t[-1] for t in eps])
        second = np.array([t[1] for t in eps if len(t) > 1])
        sec = f"{np.mean(second < 7.5):.0%} of {len(second)}" if len(second) else "-"
        print(f"| {policy} | {len(eps)} | {np.mean(last < 7.5):.0%} | {np.mean((last >= 7.5) & (last < 22.5)):.0%} | "
              f"{np.mean(last >= 22.5):.0%} | {sec} |")


if __name__ == "__main__":
    main()
