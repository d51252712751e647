"""Calibration in the loop, on a hand-made episodes.csv: which rows count as executed grasps, the
ECE against hand-computed values, its interval and noise floor, and the section and plot in the report."""

from __future__ import annotations

import numpy as np
import pytest

from acevis.eval.loop_calibration import executed_grasps, loop_calibration
from acevis.eval.report import write_report
from acevis.eval.store import EpisodeStore, read_rows

# policy "p": five grasps at q 0.95 (4 succeed) and five at q 0.55 (3 succeed): ECE = 0.5 * 0.15 + 0.5 * 0.05
P_ROWS = [(0.95, "success")] * 4 + [(0.95, "failure")] + [(0.55, "success")] * 3 + [(0.55, "failure")] * 2


def write_csv(path) -> None:
    with EpisodeStore(path) as st:
        for i, (q, o) in enumerate(P_ROWS):
            st.append({"policy": "p", "seed": 100 + i, "episode": i, "outcome": o, "success": o == "success",
                       "n_views": 2, "executed_quality": q, "stop_reason": "quality_reached"})
        # tried nothing in physics: not counted, whatever quality they carry
        st.append({"policy": "p", "seed": 110, "episode": 10, "outcome": "aborted", "success": 0, "n_views": 8,
                   "executed_quality": 0.1})
        st.append({"policy": "p", "seed": 111, "episode": 11, "outcome": "not_executable", "success": 0, "n_views": 1,
                   "executed_quality": 0.9})
        st.append({"policy": "p", "seed": 112, "episode": 12, "outcome": "error", "success": 0, "n_views": 0})
        # policy "q": perfectly confident and always right
        for i in range(6):
            st.append({"policy": "q", "seed": 100 + i, "episode": i, "outcome": "success", "success": 1, "n_views": 1,
                       "executed_quality": 1.0})


def test_executed_grasps_are_the_rows_tried_in_physics(tmp_path):
    write_csv(tmp_path / "episodes.csv")
    by = executed_grasps(read_rows(tmp_path / "episodes.csv"))
    q, y, seeds = by["p"]
    assert len(q) == 10 and y.sum() == 7 and seeds.tolist() == list(range(100, 110))
    np.testing.assert_allclose(q, [0.95] * 5 + [0.55] * 5)


def test_ece_interval_and_noise_floor_of_the_hand_made_csv(tmp_path):
    write_csv(tmp_path / "episodes.csv")
    p, q = loop_calibration(read_rows(tmp_path / "episodes.csv"), order=["p", "q"])
    assert (p.policy, p.n) == ("p", 10)
    assert p.mean_q == pytest.approx(0.75) and p.success == pytest.approx(0.7)
    assert p.ece == pytest.approx(0.5 * 0.15 + 0.5 * 0.05)
    assert [(b["n"], round(b["mean_q"], 6), b["success"]) for b in p.reliability] == [(5, 0.55, 0.6), (5, 0.95, 0.8)]
    assert 0.0 <= p.ece_lo <= p.ece <= p.ece_hi <= 1.0
    assert 0.05 < p.noise_floor_p95 < 0.5  # ten grasps: a perfect predictor's ECE is far from 0 by chance
    assert q.ece == 0.0 and q.noise_floor_p95 == 0.0 and q.ece_hi == 0.0  # q = 1 can only come out as successes


def test_report_has_the_calibration_section_and_plot(tmp_path):
    import matplotlib.image as mpimg

    write_csv(tmp_path / "episodes.csv")
    rep = write_report(tmp_path, order=["p", "q"])
    md = rep.table_md.read_text()
    section = md[md.index("## Calibration in the loop"):]
    line_p = next(line for line in section.splitlines() if line.startswith("| p |"))
    assert line_p.startswith("| p | 10 | 0.750 | 70.0 % | +5.0 pts | 0.100 [")
    assert "| q | 6 | 1.000 | 100.0 % | +0.0 pts | 0.000 [0.000, 0.000] | 0.000 |" in section
    png = tmp_path / "calibration.png"
    assert png in rep.plots
    img = mpimg.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and float(np.std(img[..., :3])) > 0.01
