"""The arm-against-hand check (acevis scenes arm-check): the per-tilt table counts what its rows say
(generated rows), a killed check resumes without repeating instances, and in SAPIEN the arm
executes the floating hand's own successful grasps from the same settled state."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.train.arm_check import COLUMNS, arm_check_report, tilt_rows

REASONS = ["success", "closed_empty", "collision_pregrasp", "ik_unreachable", "slipped"]


@st.composite
def ring_rows(draw, view: bool = False):
    rows = []
    for seed in range(draw(st.integers(1, 6))):
        for ring in ("0", "45"):
            tried = draw(st.integers(0, 40))
            hand_ok = draw(st.integers(0, tried))
            reasons = draw(st.lists(st.sampled_from(REASONS), max_size=min(3, hand_ok)))
            model = draw(st.booleans())
            rows.append({"seed": str(seed), "family": "packed", "ring": ring, "tried": str(tried),
                         "hand_ok": str(hand_ok), "arm_n": str(len(reasons)),
                         "arm_ok": str(reasons.count("success")), "reasons": ";".join(reasons),
                         "model_q": f"{draw(st.floats(0, 1)):.4f}" if model else "",
                         "model_hand": str(int(draw(st.booleans()))) if model else "",
                         "model_arm": str(int(draw(st.booleans()))) if model else "",
                         "model_reason": draw(st.sampled_from(REASONS)) if model else ""})
            if view:
                view_tried = draw(st.integers(1, 128))
                rows[-1].update(view_tried=str(view_tried), view_ok=str(draw(st.integers(0, view_tried))))
    return rows


@settings(max_examples=60, deadline=None)
@given(rows=ring_rows())
def test_the_tilt_table_counts_its_rows(rows):
    tilts = {t.ring: t for t in tilt_rows(rows)}
    assert sorted(tilts) == [0.0, 45.0]
    for ring, t in tilts.items():
        rr = [r for r in rows if float(r["ring"]) == ring]
        assert t.instances == len(rr)
        assert t.with_grasp == sum(int(r["hand_ok"]) > 0 for r in rr)
        assert t.arm_n == sum(len([x for x in r["reasons"].split(";") if x]) for r in rr)
        assert t.arm_ok + sum(t.reasons.values()) == t.arm_n
        mm = [r for r in rr if r["model_q"]]
        assert t.model_n == len(mm) and t.model_arm == sum(int(r["model_arm"]) for r in mm)
        assert sum(t.model_reasons.values()) == sum(r["model_reason"] != "success" for r in mm)
    text = arm_check_report(rows)
    assert text.count("\n| 0 |") == 2 and text.count("\n| 45 |") == 2  # both tables, one line per tilt
    t0 = tilts[0.0]
    assert f"| 0 | {t0.instances} | " in text


@settings(max_examples=60, deadline=None)
@given(rows=ring_rows(view=True))
def test_the_view_oracle_table_counts_the_models_own_views(rows):
    """--view-oracle: per tilt, the share of instances whose own view had a hand grasp, the arm's
    success with the model's grasp, their difference, and the arm's success where the view had one,
    each read back from the rendered line."""
    from acevis.eval.metrics import wilson
    from acevis.train.arm_check import view_oracle_section

    text = arm_check_report(rows)
    assert text.count("## The model's own view") == 1
    section = "\n".join(view_oracle_section(rows))
    for ring in ("0", "45"):
        rr = [r for r in rows if r["ring"] == ring]
        have = [r for r in rr if int(r["view_ok"]) > 0]
        arm = sum(bool(r["model_q"]) and r["model_arm"] == "1" for r in rr)
        hit = sum(bool(r["model_q"]) and r["model_arm"] == "1" for r in have)
        line = next(x for x in section.splitlines() if x.startswith(f"| {ring} | "))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[1] == str(len(rr))
        assert cells[3].startswith(f"{100 * len(have) / len(rr):.1f} %")
        assert cells[4] == f"{sum(int(r['view_ok']) for r in rr)} ({sum(int(r['view_tried']) for r in rr)})"
        assert float(cells[6]) == pytest.approx(100 * (arm - len(have)) / len(rr), abs=0.051)
        assert cells[7] == ("-" if not have else f"{100 * wilson(hit, len(have)).value:.1f} % "
                            f"[{100 * wilson(hit, len(have)).lo:.1f}, {100 * wilson(hit, len(have)).hi:.1f}]")
    plain = [{k: v for k, v in r.items() if not k.startswith("view_")} for r in rows]
    assert "## The model's own view" not in arm_check_report(plain)


def test_a_torn_last_line_is_not_an_instance(tmp_path):
    from acevis.train.arm_check import read_arm_rows

    path = tmp_path / "arm_check.csv"
    path.write_text(",".join(COLUMNS) + "\n1,packed,0,16,2,2,2,success;success,0.9,1,1,success\n2,packed,0,16")
    assert [r["seed"] for r in read_arm_rows(path)] == ["1"]


@settings(max_examples=60, deadline=None)
@given(rows=ring_rows(), flips=st.lists(st.booleans(), min_size=12, max_size=12))
def test_the_paired_comparison_counts_discordant_pairs(rows, flips):
    """Model B = model A with some outcomes flipped: per ring the discordant counts are the flips, the
    success counts follow, and a model against itself has p = 1."""
    from acevis.train.arm_check import paired_tilts

    def ok(r):
        return bool(r["model_q"]) and r["model_arm"] == "1"

    other = []
    for i, r in enumerate(rows):
        r2 = dict(r)
        if flips[i % len(flips)]:
            r2.update(model_q="0.5", model_arm="0" if ok(r) else "1")
        other.append(r2)
    for t in paired_tilts(rows, other):
        rr = [(a, b) for a, b in zip(rows, other, strict=True) if float(a["ring"]) == t.ring]
        assert t.n == len(rr) and t.a_ok == sum(ok(a) for a, _ in rr) and t.b_ok == sum(ok(b) for _, b in rr)
        assert t.only_a == sum(ok(a) and not ok(b) for a, b in rr) and t.only_b == sum(ok(b) and not ok(a) for a, b in rr)
        assert t.b_ok - t.a_ok == t.only_b - t.only_a
    assert all(t.p == 1.0 and t.only_a == t.only_b == 0 for t in paired_tilts(rows, rows))


def test_oracle_from_refuses_a_folder_of_other_settings_or_seeds(tmp_path):
    """--oracle-from: a folder checked with another per_ring, hand rule or without the seeds is refused
    by name before anything runs."""
    import json

    from acevis.train.arm_check import ARM_CHECK_POLAR_DEG, ArmCheckSpec, run_arm_check

    old = tmp_path / "old"
    old.mkdir()
    (old / "arm_check.json").write_text(json.dumps({"scenes": "packed", "lift_height": 0.1, "per_ring": 2,
                                                    "polar_deg": list(ARM_CHECK_POLAR_DEG)}))
    (old / "arm_check.csv").write_text(",".join(COLUMNS) + "\n7,packed,0,16,2,2,2,success;success,0.9,1,1,success\n")
    with pytest.raises(ValueError, match="per_ring is 2"):
        run_arm_check(ArmCheckSpec(per_ring=3, oracle_from=str(old)), [7], tmp_path / "a", workers=1, progress=False)
    with pytest.raises(ValueError, match="hand_approach is 'fail'"):
        run_arm_check(ArmCheckSpec(per_ring=2, oracle_from=str(old), hand_approach="push"), [7], tmp_path / "b",
                      workers=1, progress=False)
    with pytest.raises(ValueError, match="1 of the seeds are not there .first 8"):
        run_arm_check(ArmCheckSpec(per_ring=2, oracle_from=str(old)), [7, 8], tmp_path / "c", workers=1, progress=False)
    with pytest.raises(ValueError, match="no arm_check.json"):
        run_arm_check(ArmCheckSpec(oracle_from=str(tmp_path)), [7], tmp_path / "d", workers=1, progress=False)
    assert not (tmp_path / "a" / "arm_check.csv").exists()


# --- in SAPIEN ----------------------------------------------------------------------------------


@pytest.mark.sim
@pytest.mark.slow
def test_the_arm_executes_the_hands_own_successful_grasps(tmp_path):
    """One packed instance: the rows' counts agree with each other, the arm lifts most of the
    floating hand's top-down successes, and a rerun of the check on the same folder adds nothing."""
    from acevis.sim import SimConfig, SimSource
    from acevis.train.arm_check import ArmVsHand

    src = SimSource(SimConfig(width=160, height=120))
    try:
        check = ArmVsHand(per_ring=3, polar_deg=(0.0, 45.0), source=src, n_azimuth=4, view_oracle=True)
        rows = check.run(3_000_000)
        view = [(r.pop("view_tried"), r.pop("view_ok")) for r in rows]  # the model's own views, labelled last
        # the model leg alone over these rows (--oracle-from): the same views, the same model columns
        as_read = {(3_000_000, float(r["ring"])): {k: str(v) for k, v in r.items()} for r in rows}
        again = ArmVsHand(per_ring=3, polar_deg=(0.0, 45.0), source=src, n_azimuth=4,
                          oracle_rows=as_read).run(3_000_000)
        chosen = ArmVsHand(per_ring=3, polar_deg=(0.0, 45.0), source=src, n_azimuth=4, oracle_rows=as_read,
                           view_choice="imagined").run(3_000_000)
    finally:
        src.close()
    assert [{k: str(v) for k, v in r.items()} for r in again] == [as_read[(3_000_000, float(r["ring"]))] for r in rows]
    assert [r["ring"] for r in rows] == ["0", "45"]
    # the imagined choice of a ring's view: top-down there is one view, so ring 0 is the random leg's
    assert {k: str(v) for k, v in chosen[0].items()} == as_read[(3_000_000, 0.0)]
    assert chosen[1]["model_q"] == "" or 0.0 <= float(chosen[1]["model_q"]) <= 1.0
    for r in rows:
        assert 0 <= r["arm_ok"] <= r["arm_n"] == min(3, r["hand_ok"]) and r["hand_ok"] <= r["tried"]
        assert len([x for x in r["reasons"].split(";") if x]) == r["arm_n"]
        assert r["model_q"] == "" or 0.0 <= float(r["model_q"]) <= 1.0
    top = rows[0]
    assert top["hand_ok"] > 0 and top["arm_ok"] >= top["arm_n"] - 1, top
    # the view oracle tries the model's view with the ring's budget (4 copies x 16 centres) and draws
    # from its own stream: the model-only rerun without it matched every other column above
    assert all(0 < tried <= 4 * 16 and 0 <= ok <= tried for tried, ok in view), view
    assert view[0][1] > 0, view  # top-down, where the ring's own (single) view had grasps too


@pytest.mark.sim
@pytest.mark.slow
def test_the_check_resumes_without_repeating_instances(tmp_path):
    from acevis.train.arm_check import ArmCheckSpec, read_arm_rows, run_arm_check

    spec = ArmCheckSpec(per_ring=1)
    run_arm_check(spec, [3_000_001], tmp_path, workers=1, progress=False)
    first = read_arm_rows(tmp_path / "arm_check.csv")
    run_arm_check(spec, [3_000_001], tmp_path, workers=1, progress=False)
    assert read_arm_rows(tmp_path / "arm_check.csv") == first and len(first) == 5
    with pytest.raises(ValueError, match="other settings"):
        run_arm_check(ArmCheckSpec(per_ring=2), [3_000_001], tmp_path, workers=1, progress=False)
    assert np.all([int(r["arm_n"]) <= 1 for r in first])


@settings(max_examples=15, deadline=None)
@given(rows=ring_rows(view=True), plain=st.booleans())
def test_the_picture_draws_the_tables_shares(rows, plain, tmp_path_factory):
    """arm_check.png's lines are the report's shares (oracle, the model's view, the arm), the
    reference model's dashed; the PNG decodes at the figure's size."""
    from PIL import Image

    from acevis.train.arm_check_plot import plot_tilts, tilt_series

    mine = [{k: v for k, v in r.items() if not k.startswith("view_")} for r in rows] if plain else rows
    series = tilt_series(tilt_rows(mine), tilt_rows(rows), "random view")
    kinds = [(s.kind, s.dashed) for s in series]
    assert kinds == [("oracle", False)] + ([] if plain else [("view", False)]) + [("arm", False), ("view", True),
                                                                                  ("arm", True)]
    tilts = tilt_rows(rows)
    arm = next(s for s in series if s.kind == "arm" and not s.dashed)
    assert arm.rings == [t.ring for t in tilts]
    assert arm.value == pytest.approx([t.model_arm / t.instances for t in tilts])
    view = next(s for s in series if s.kind == "view" and s.dashed)
    assert view.value == pytest.approx([t.view_with / t.instances for t in tilts])
    assert all(lo <= v <= hi for s in series for v, lo, hi in zip(s.value, s.lo, s.hi, strict=True))
    out = plot_tilts(series, tmp_path_factory.mktemp("png") / "arm_check.png", "title")
    with Image.open(out) as im:
        assert im.size == (704, 440)
