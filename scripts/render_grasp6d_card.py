"""Render the 6-DoF detector's model card (acevis/core/grasp6d/CARD.md) and its line in the ACE
model card from the checkpoint they describe.

    .venv/bin/python scripts/render_grasp6d_card.py [--check]

Reads acevis/core/grasp6d/weights/grasp6d.pt (its metadata: data, training, held-out metrics by
approach tilt, calibration; hashes checked), the fine-tune's docs/results/grasp6d-push/metrics.jsonl
(the starting network's held-out metrics, epoch 0) and, when present, docs/results/table1-paper/episodes.csv
(the grasps the baselines executed with it in the loop). --check: exit 1 when a committed file
differs from a fresh render.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from render_common import pct as common_pct  # noqa: E402
from render_common import with_block, write_or_check  # noqa: E402

from acevis.core.grasp6d.checkpoint import DEFAULT_GRASP6D_CHECKPOINT, load_grasp6d_checkpoint  # noqa: E402

CARD = ROOT / "acevis" / "core" / "model" / "CARD.md"
OWN_CARD = ROOT / "acevis" / "core" / "grasp6d" / "CARD.md"
LOOP = ROOT / "docs" / "results" / "table1-paper" / "episodes.csv"
START, END = "<!-- grasp6d:start (scripts/render_grasp6d_card.py) -->", "<!-- grasp6d:end -->"
BASELINES = ("initial-view", "top-view", "fixed-traj", "breyer-ig", "giga-nbv")



def pct(x: float) -> str:
    return common_pct(x, "-")


TRAIN_LOG = ROOT / "docs" / "results" / "grasp6d-push" / "metrics.jsonl"
"""The shipped fine-tune's metrics.jsonl (`acevis train-6dof --init-from`: epoch 0 is the starting network on
the same held-out TSDFs), for a checkpoint whose metadata predates ``metrics_before``."""


def before_from_log(meta: dict) -> dict:
    import json

    if not TRAIN_LOG.is_file():
        return {}
    first = json.loads(TRAIN_LOG.read_text().splitlines()[0])
    last = [json.loads(ln) for ln in TRAIN_LOG.read_text().splitlines() if ln.strip()]
    ok = first.get("epoch") == 0 and any(d.get("step") == meta.get("step") and d.get("auc") == (meta.get("metrics") or {}).get("auc")
                                         for d in last)
    return first if ok else {}


def render() -> tuple[str, str]:
    path = DEFAULT_GRASP6D_CHECKPOINT
    obj = load_grasp6d_checkpoint(path)
    meta, cfg, cal = obj.get("meta", {}), obj["config"], obj["calibration"]
    m = meta.get("metrics", {})
    data = meta.get("data_summary", {})
    tc = meta.get("train_config", {})
    n_par = sum(int(t.numel()) for t in obj["state_dict"].values())
    sidecar = path.with_name(path.name + ".sha256").read_text().split()[0]
    seeds = meta.get("seed_range") or ""
    start = (meta.get("metrics_before") or before_from_log(meta)) if tc.get("init_from") else {}
    push = (", labels whose hand pushes through approach contacts as the arm does (round 4)"
            if "rounds/r4" in str(meta.get("data_dir", "")) else "")
    lines = [
        "# Model card: the 6-DoF grasp detector of the baselines (`grasp6d.pt`)",
        "",
        "<!-- rendered by scripts/render_grasp6d_card.py from the checkpoint's own metadata: do not edit -->",
        "",
        "A second, smaller model ships beside ACE-NBV's ([its card](../model/CARD.md)) for the baselines, as in the "
        "papers they come from: a GIGA-style network (fused TSDF -> quality, rotation and width at any point, **no "
        "view input**) with VGN's selection (Gaussian-smoothed quality, local maxima, the fingertip inside the target "
        "box) and no grasp centre in front of the observed surface (our frame's centre is between the pads: "
        "`centre_free_tsdf`). `acevis policies` lists which policy uses it (`detector=6dof`; `--preset table1-paper`, "
        "[results](../../../docs/results/table1-paper.md)). Intended use: grasp detection on a fused 40^3 TSDF of a "
        "30 cm cube around a tabletop target, parallel-jaw Panda hand; out of scope: other grippers, cube sizes or "
        "scenes unlike packed clutter (it never saw a shelf or a wall). Licence and citation: the repository's "
        "(Apache-2.0); GIGA: Jiang et al., RSS 2021; VGN: Breyer et al., CoRL 2020.",
        "",
        "```python",
        "from acevis.core.grasp6d.detector import Grasp6DDetector",
        "grasps = Grasp6DDetector().detect(volume, target_bbox, None, torch.Generator())  # TSDFVolume, Bbox",
        "print(grasps.best())  # pose (4, 4) world, width (m), calibrated quality",
        "```",
        "",
        "| | |",
        "|---|---|",
        f"| file | `acevis/core/grasp6d/weights/grasp6d.pt`, {path.stat().st_size / 1e6:.1f} MB, sha256 `{sidecar[:16]}...` |",
        f"| architecture | tri-plane encoder ({cfg['feat_dim']} channels, U-Net base {cfg['unet_base']}) + {cfg['blocks']} "
        f"residual blocks of {cfg['hidden']} -> quality, approach + closing axis, width; {n_par:,} parameters |",
        f"| data | the datagen v2 shards ACE trains on{(' (' + seeds + ')') if seeds else ''}{push}: {data.get('scenes', 0):,} scenes, "
        f"{data.get('grasps', 0):,} labelled grasps ({pct(data.get('positive_rate', float('nan')))} positive), "
        f"every TSDF of a target paired with all its grasps, any approach |",
        *([f"| fine-tuned from | `{tc['init_from']}` (sha256 `{str(meta.get('init_from_sha256') or '')[:16]}...`, "
           f"[the previous file](../../../docs/history/checkpoints.md#the-baselines-6-dof-detector)) on these labels (`acevis train-6dof --init-from`); on the same held-out TSDFs "
           f"before: AUC {start.get('auc', float('nan')):.3f}, top-1 {pct(start.get('top1', float('nan')))} |"]
          if tc.get("init_from") else []),
        f"| training | `acevis train-6dof` GIGA's loss, Adam {tc.get('lr')}, {tc.get('batch_tsdfs')} TSDFs x "
        f"{tc.get('grasps_per_tsdf')} grasps per step; {meta.get('step', 0):,} steps ({meta.get('epoch', 0)} "
        f"epoch{'s' if meta.get('epoch', 0) != 1 else ''}), "
        f"{meta.get('train_hours', 0.0):.2f} h on {meta.get('threads', '?')} CPU threads |",
        f"| held-out ({min(int(tc.get('val_max_tsdfs', 0) or 0), int(meta.get('val_tsdfs', 0))):,} of the "
        f"{meta.get('val_tsdfs', 0):,} TSDFs of unseen scenes, {m.get('n', 0):,} labels) | AUC {m.get('auc', float('nan')):.3f}; "
        f"top-1 (each TSDF's best-scored labelled grasp) {pct(m.get('top1', float('nan')))} where "
        f"{pct(m.get('top1_oracle', float('nan')))} have a good one; positives' approach predicted within "
        f"{m.get('approach_err_deg_median', float('nan')):.0f} deg (median) |",
        f"| calibration | Platt on the held-out labels (floating-hand physics): a = {cal.get('a', 1.0):.3f}, "
        f"b = {cal.get('b', 0.0):.3f}, {cal.get('info', {}).get('n', 0):,} labels |",
        "",
        "Held out, by the labelled grasp's approach tilt from straight down:",
        "",
        "| tilt | labels | positive | AUC | top-1 | any good (oracle) |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for k, b in (m.get("by_tilt") or {}).items():
        lines.append(f"| {k} deg | {b.get('n', 0):,} | {pct(b.get('positive_rate', float('nan')))} | "
                     f"{b.get('auc', float('nan')):.3f} | {pct(b.get('top1', float('nan')))} | "
                     f"{pct(b.get('top1_oracle', float('nan')))} |")
    if LOOP.is_file():
        from acevis.eval.loop_calibration import calibration_table, loop_calibration
        from acevis.eval.store import read_rows

        rows = [r for r in read_rows(LOOP) if r["policy"] in BASELINES]
        if rows:
            lines += ["", "In the loop (`--preset table1-paper`, the arm executing the best grasp that passes; "
                          "[docs/results/table1-paper](../../../docs/results/table1-paper/)):", "",
                      calibration_table(loop_calibration(rows, BASELINES, n_boot=200)).rstrip()]
    lines += ["", "Limitations: one grasp per point (GIGA's), so a point whose good grasps come from two sides keeps one; "
              "calibrated on floating-hand labels, not on the arm (the in-loop table above is the arm's); trained on the "
              "same packed-clutter scenes as ACE-NBV."]
    card = "\n".join(lines) + "\n"
    line = (f"{START}\n**Also shipped**: the baselines' 6-DoF detector `grasp6d.pt` (GIGA-style, held-out AUC "
            f"{m.get('auc', float('nan')):.3f}): [its own card](../grasp6d/CARD.md).\n{END}")
    return card, line


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--check", action="store_true", help="fail when the committed files differ from a fresh render")
    args = ap.parse_args()
    card, line = render()
    new = with_block(CARD.read_text(), START, END, line)
    if new is None:
        print(f"render_grasp6d_card: {CARD} has no {START} ... {END} block", file=sys.stderr)
        return 2
    return write_or_check("render_grasp6d_card", [(CARD, new), (OWN_CARD, card)], args.check)


if __name__ == "__main__":
    raise SystemExit(main())
