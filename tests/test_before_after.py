"""scripts/before_after.py: each policy of one eval folder paired with itself in another."""

from __future__ import annotations

import sys
from pathlib import Path

from test_eval_compare import _eval

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "scripts"))
from before_after import before_after, main  # noqa: E402


def test_a_threshold_change_is_counted_scene_by_scene(tmp_path, capsys):
    """The same scenes with q_min 0 and a q_min that aborts some: the table's SRs and the scenes only
    one side solved are those of the two episodes.csv files, seed by seed."""
    rows = _eval(tmp_path / "a", 0.0, episodes=8)
    a = {r["seed"]: r["outcome"] == "success" for r in rows}
    qs = sorted(float(r["executed_quality"]) for r in rows if r["executed_quality"])
    b = {r["seed"]: r["outcome"] == "success" for r in _eval(tmp_path / "b", qs[len(qs) // 2], episodes=8)}
    only_b = sum(b[s] and not a[s] for s in a)
    only_a = sum(a[s] and not b[s] for s in a)
    assert only_a > 0  # the higher threshold aborted some successes: the pairing has something to count
    text = before_after(tmp_path / "a", tmp_path / "b")
    row = next(ln for ln in text.splitlines() if ln.startswith("| fixed-traj |"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[1] == "8"
    assert cells[2] == f"{100 * sum(a.values()) / 8:.1f} %" and cells[3] == f"{100 * sum(b.values()) / 8:.1f} %"
    assert cells[5] == f"{only_b} / {only_a}"
    assert "episodes.csv sha256" in text
    assert main([str(tmp_path / "a"), str(tmp_path / "nothing")]) == 2
    assert "nothing: no episodes.csv" in capsys.readouterr().err
