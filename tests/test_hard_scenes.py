"""The hard scene families (Table 2): the generators' geometry for generated seeds (pure numpy),
the scene-set option, and in SAPIEN: the same seed gives the same instance, fixtures never move and
are never the target, the target shows in the perturbed initial view, a hand from above cannot
grasp it while the oracle finds a grasp from the side, and the arm's reachability filter."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from acevis.sim.clutter import polygons_overlap
from acevis.sim.hard_scenes import (
    FAMILIES,
    FIXTURE_PREFIX,
    NEIGHBOUR_GAP,
    TARGET,
    SceneSetError,
    check_scene_set,
    family_of,
    make_instance,
    scene_set_names,
)

SEEDS = st.integers(0, 2**40)


def _bounds(p) -> tuple[np.ndarray, np.ndarray]:
    v = p.shape.vertices @ p.initial_pose()[:3, :3].T + p.initial_pose()[:3, 3]
    return v.min(0), v.max(0)


@settings(max_examples=60, deadline=None)
@given(family=st.sampled_from(FAMILIES), seed=SEEDS, attempt=st.integers(0, 5))
def test_instances_are_deterministic_and_well_formed(family, seed, attempt):
    a, b = make_instance(family, seed, attempt), make_instance(family, seed, attempt)
    assert [p.name for p in a.layout] == [p.name for p in b.layout]
    assert all(np.array_equal(p.initial_pose(), q.initial_pose()) for p, q in zip(a.layout, b.layout, strict=True))
    names = [p.name for p in a.layout]
    assert len(set(names)) == len(names) and a.target == TARGET == names[0]
    assert all(p.static == p.name.startswith(FIXTURE_PREFIX) for p in a.layout)
    assert not a.layout[0].static and family_of(f"hard:{family}", seed) == family
    assert abs(a.d_polar_deg) <= 4 and abs(a.d_azimuth_deg) <= 6 and abs(a.d_distance) <= 0.03
    lo_t, hi_t = _bounds(a.layout[0])
    assert lo_t[2] > -1e-9 and hi_t[2] <= 0.10 + 0.003  # stands on the table (dropped 2 mm)
    movable = [p for p in a.layout if not p.static]
    for i, p in enumerate(movable):  # objects start apart
        for q in movable[i + 1:]:
            assert not polygons_overlap(p.world_footprint(), q.world_footprint(), 0.0), (p.name, q.name)
    for p in a.layout:
        if not p.static:
            continue
        lo, hi = _bounds(p)
        assert lo[2] >= -1e-6, p.name  # fixtures stand on (or above) the table
        overlap = np.all(lo[:2] < hi_t[:2]) and np.all(hi[:2] > lo_t[:2])
        if overlap:  # a fixture over the target leaves room for a 5 cm lift, not for a top-down hand
            clearance = lo[2] - hi_t[2] + 0.002
            assert 0.06 <= clearance <= 0.085, (p.name, clearance)


@settings(max_examples=40, deadline=None)
@given(family=st.sampled_from(["tall-neighbours", "corner"]), seed=SEEDS)
def test_long_targets_are_too_long_for_the_hand_and_have_finger_room_beside(family, seed):
    inst = make_instance(family, seed)
    t = inst.layout[0]
    lo_t, hi_t = _bounds(t)
    assert hi_t[0] - lo_t[0] > 0.08 + 0.004  # wider than the open hand along x
    for p in inst.layout[1:]:
        lo, hi = _bounds(p)
        if hi[0] > lo_t[0] and lo[0] < hi_t[0] and hi[2] > 0.15:  # a tall thing beside the target
            gap = max(lo[1] - hi_t[1], lo_t[1] - hi[1])
            assert NEIGHBOUR_GAP[0] - 1e-9 <= gap <= NEIGHBOUR_GAP[1] + 1e-9, (p.name, gap)


@settings(max_examples=100, deadline=None)
@given(text=st.text(max_size=20))
def test_scene_sets_are_named_or_refused_in_one_line(text):
    from acevis.sim.config import SimConfig

    if text in scene_set_names():
        assert check_scene_set(text) == text and SimConfig(scenes=text).scenes == text
        return
    with pytest.raises(SceneSetError, match="unknown scene set"):
        check_scene_set(text)
    with pytest.raises(ValueError, match=r"SimConfig.scenes: must be one of packed, hard, hard:shelf"):
        SimConfig(scenes=text)


def test_hard_cycles_the_families_by_seed():
    assert [family_of("hard", s) for s in range(10, 20)] == [FAMILIES[s % 5] for s in range(10, 20)]
    assert family_of("packed", 3) is None and family_of("hard:corner", 3) == "corner"


# --- in SAPIEN ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def source():
    from acevis.sim import SimConfig, SimSource

    src = SimSource(SimConfig(width=160, height=120, scenes="hard", lift_height=0.05, noise=False))
    yield src
    src.close()


@pytest.mark.sim
def test_each_family_resets_to_the_same_instance_with_a_visible_target(source):
    for seed in range(5):
        a = source.reset(seed)
        poses_a = source.world.object_poses()
        fixtures = [o for o in source.world.objects if o.static]
        b = source.reset(seed)
        poses_b = source.world.object_poses()
        assert a.info["scene_family"] == FAMILIES[seed % 5] and a.info["target"] == TARGET
        assert poses_a.keys() == poses_b.keys() and all(np.array_equal(poses_a[k], poses_b[k]) for k in poses_a)
        assert a.info["target_visible_pixels"] >= source.config.min_target_pixels_scaled
        assert np.allclose(a.T_world_cam0, b.T_world_cam0)
        assert a.info["fixtures"] == [o.name for o in fixtures] and all(o.name != TARGET for o in fixtures)
        assert all(TARGET != o.name for o in source.world.objects if o.static)
        assert any(o.name == TARGET for o in source.world.movable_objects)
        before = {o.name: o.T_world_obj for o in fixtures}
        source.world.step(120)
        assert all(np.array_equal(before[n], source.world.object(n).T_world_obj) for n in before)
    # the perturbed initial views differ between instances (the arm starts elsewhere)
    cams = [source.reset(s).T_world_cam0[:3, 3] for s in (0, 5)]
    assert np.linalg.norm(cams[0] - cams[1]) > 1e-3
    scene = {o.name for o in source.reset(0).scene}
    assert {"table", TARGET, "fixture_shelf_board"} <= scene  # what recordings and the viewer get


@pytest.mark.sim
@pytest.mark.slow
def test_the_oracle_finds_side_grasps_but_none_from_above_on_a_shelf(source):
    from acevis.train.oracle import GraspOracle

    oracle = GraspOracle(polar_deg=(0.0, 15.0, 60.0, 75.0), n_azimuth=6, source=source)
    res = oracle.check(5)  # seed 5 of the hard set: a shelf
    assert res.family == "shelf" and res.tried[0.0] > 0 and res.tried[75.0] > 0
    assert not res.top_down_success and res.succeeded[0.0] == res.succeeded[15.0] == 0
    assert res.any_success and res.succeeded[60.0] + res.succeeded[75.0] > 0
    row = res.row()
    assert row["any"] == 1 and row["top_down"] == 0 and row["ok_75"] == res.succeeded[75.0]


@pytest.mark.sim
def test_reachable_only_drops_grasps_the_arm_cannot_reach(source):
    from acevis.core.grasp import GraspSet
    from acevis.core.loop import drop_unreachable

    setup = source.reset(3)
    c = setup.target_bbox.center
    down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # approach -z (from above)
    up = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])  # approach +z: from under the table
    poses = np.stack([np.eye(4)] * 3)
    poses[0, :3, :3], poses[0, :3, 3] = up, c  # best quality, unreachable
    poses[1, :3, :3], poses[1, :3, 3] = down, c + [0, 0, 0.02]
    poses[2, :3, :3], poses[2, :3, 3] = down, c + [0, 0, 0.03]
    gs = GraspSet(poses[:, :3, 3], poses[:, :3, :3], np.full(3, 0.08), np.array([0.9, 0.8, 0.7]))
    assert not source.grasp_reachable(gs[0]) and source.grasp_reachable(gs[1])
    left, dropped = drop_unreachable(gs, source.grasp_reachable)
    assert dropped == 1 and len(left) == 2 and np.allclose(sorted(left.qualities), [0.7, 0.8])
    none, n = drop_unreachable(gs.select(np.array([0])), source.grasp_reachable)
    assert len(none) == 0 and n == 1


# --- the per-family report and the scenes command ------------------------------------------------


def _rows(n_seeds: int = 20, base: int = 1_000_000) -> list[dict]:
    """ace-nbv succeeds on odd seeds, top-view on seeds = 0 mod 5 (the shelf family), with times."""
    out = []
    for s in range(base, base + n_seeds):
        out.append({"policy": "ace-nbv", "seed": str(s), "outcome": "success" if s % 2 else "failure",
                    "n_views": "3", "robot_time": "5.0", "planning_time": "1.5"})
        out.append({"policy": "top-view", "seed": str(s), "outcome": "success" if s % 5 == 0 else "aborted",
                    "n_views": "1", "robot_time": "0.5", "planning_time": "0.1"})
    return out


def test_family_tables_count_each_familys_seeds():
    from acevis.eval.families import family_table, paper_trials_table, rows_by_family, time_table

    rows = _rows()
    fams = rows_by_family(rows, "hard")
    assert list(fams) == list(FAMILIES) and all(len(v) == 8 for v in fams.values())  # 4 seeds x 2 policies
    table = family_table(rows, "hard", ["top-view", "ace-nbv"])
    top = next(line for line in table.splitlines() if line.startswith("| top-view"))
    assert top.split(" | ")[1].startswith("100 % [51, 100] (1.00)") and "0 % [0, 49] (1.00)" in top
    assert top.rstrip(" |").endswith("20 % [8, 42] (1.00)")  # 4 of 20 overall
    paper = paper_trials_table(rows, "hard", trials=2)
    ace = next(line for line in paper.splitlines() if line.startswith("| ace-nbv"))
    # first 2 seeds of shelf: 1000000 and 1000005 (one odd) ; all: 5 of 10, 3 views, 6.5 s; paper 20/25
    assert ace.split(" | ")[1] == "1/2" and " | 5/10 | 3.00 | 6.5 | 20/25 | 3.00 | 22.9 |" in ace
    assert "| top-view | 6.50" not in time_table(rows) and "| ace-nbv | 6.50 [6.50, 6.50] | 5.00 | 1.50 |" in time_table(rows)
    assert family_table(rows, "packed") == "" and paper_trials_table(rows, "packed") == ""


def test_paper_totals_are_the_papers_table_2():
    from acevis.eval.families import PAPER_TABLE2, paper_totals

    assert [paper_totals(p)[0] for p in ("top-view", "fixed-traj", "giga-nbv", "breyer-ig", "ace-nbv")] == [6, 16, 18, 16, 20]
    assert all(sum(r[:3]) == 5 for rows in PAPER_TABLE2.values() for r in rows)  # SR + FR + AR = 5 trials
    assert paper_totals("ace-nbv")[3] == pytest.approx(3.0) and paper_totals("initial-view") is None


@pytest.mark.parametrize("argv, expect", [
    (["scenes", "check", "--scenes", "hard:attic", "--out", "X"], "unknown scene set 'hard:attic'"),
    (["scenes", "check", "--scenes", "packed", "--out", "X"], "not packed"),
    (["scenes", "pictures", "--out", "x.jpg"], "--out must be a .png file"),
])
def test_scenes_command_refuses_bad_values_in_one_line(argv, expect, capsys, tmp_path, monkeypatch):
    from acevis.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and expect in err[0], err
    assert not (tmp_path / "X").exists()


def test_scenes_lists_every_family(capsys):
    from acevis.cli import main

    assert main(["scenes"]) == 0
    out = capsys.readouterr().out
    assert all(f"``{f}``" in out for f in FAMILIES) and "hard:tall-neighbours" in out
