"""Training curves of an ``acevis train`` run (``metrics.jsonl``) as one PNG."""

from __future__ import annotations

import json
from pathlib import Path


def plot_history(metrics_jsonl: str | Path, out_png: str | Path, title: str = "ACE-NBV training") -> Path:
    """Validation AUC / precision at q > 0.9 / accuracy and depth L1 (cm) against training steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in Path(metrics_jsonl).read_text().splitlines() if line.strip()]
    steps = [r["step"] for r in rows]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.4))
    for key, label in (("auc", "AUC"), ("precision_at_0.9", "precision at q > 0.9"), ("accuracy", "accuracy")):
        a.plot(steps, [r.get(key, float("nan")) for r in rows], label=label)
    bal = [r.get("balanced", {}).get("auc", float("nan")) for r in rows]
    a.plot(steps, bal, "--", label="AUC (balanced)")
    a.set_xlabel("training step")
    a.set_ylim(0.4, 1.0)
    a.grid(alpha=0.3)
    a.legend(fontsize=8)
    a.set_title("grasp quality, held-out scenes")
    for key, label in (("depth_l1_unseen_target_m", "unseen views"), ("depth_l1_seen_target_m", "seen views")):
        b.plot(steps, [100 * r.get(key, float("nan")) for r in rows], label=label)
    b.axhline(1.0, color="k", lw=0.8, ls=":", label="target 1 cm")
    b.set_xlabel("training step")
    b.set_ylabel("depth L1 in the target bbox (cm)")
    b.grid(alpha=0.3)
    b.legend(fontsize=8)
    b.set_title("synthesised depth")
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
