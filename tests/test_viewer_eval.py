"""The web app on an `acevis eval` folder, without a browser: reading the folder, filtering,
sorting and paging (also on a 400 x 8 folder), finding recordings, re-running an unrecorded
episode with the evaluation's own worker, and the app's Evaluation tab opening and comparing rows."""

from __future__ import annotations

import csv
import math

import pytest
from browser import free_port, untrained_model_scorer, wait_until
from test_eval_fixtures import SeededSource, policy_factory

from acevis.core.loop import LoopConfig
from acevis.eval.runner import evaluate
from acevis.eval.spec import EvalConfig
from acevis.eval.store import COLUMNS
from acevis.viewer.evaluation import EvalFolder, EvalFolderError, is_eval_folder, parse_filter

POLICIES = ["fixed-traj", "breyer-ig"]
SOURCE = "test_eval_fixtures:SeededSource"


@pytest.fixture(scope="module")
def eval_dir(tmp_path_factory):
    """A small real evaluation (analytic scenes, deterministic detector): failures recorded."""
    out = tmp_path_factory.mktemp("eval")
    cfg = EvalConfig(policies=list(POLICIES), episodes=4, workers=0, loop=LoopConfig(t_max=3), log="failures",
                     source=SOURCE)
    evaluate(cfg, out, source_factory=SeededSource, policy_factory=policy_factory, progress=False)
    return out


def synthetic_csv(path, n_seeds: int = 400, policies: tuple[str, ...] = tuple(f"policy-{k}" for k in range(8))) -> None:
    """An episodes.csv of n_seeds x len(policies) rows with varied outcomes (no recordings)."""
    outcomes = ("success", "failure", "aborted", "success")
    with path.open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(COLUMNS))
        w.writeheader()
        for s in range(n_seeds):
            for j, p in enumerate(policies):
                w.writerow({"policy": p, "seed": 1000000 + s, "episode": s, "outcome": outcomes[(s + j) % 4],
                            "success": int(outcomes[(s + j) % 4] == "success"), "n_views": 1 + (s * 7 + j) % 8,
                            "best_quality": round(0.5 + ((s * 13 + j) % 50) / 100, 3),
                            "episode_time": 1.0 + (s % 10) / 3, "stop_reason": "max_views"})


def test_a_400_by_8_folder_loads_once_and_pages(tmp_path):
    synthetic_csv(tmp_path / "episodes.csv")
    assert is_eval_folder(tmp_path) and not is_eval_folder(tmp_path / "episodes.csv")
    folder = EvalFolder(tmp_path)
    assert len(folder.rows) == 3200 and len(folder.policies) == 8
    page = folder.query("policy-3 failures", sort="best quality", descending=True, page=0, page_size=15)
    want = [r for r in folder.rows if r.policy == "policy-3" and r.outcome == "failure"]
    assert page.total == len(want) == 100 and len(page.rows) == 15 and page.pages == math.ceil(100 / 15)
    q = [r.best_quality for r in page.rows]
    assert q == sorted(q, reverse=True) and q[0] == max(r.best_quality for r in want)
    last = folder.query("policy-3 failures", sort="best quality", descending=True, page=99, page_size=15)
    assert last.page == last.pages - 1 and len(last.rows) == 100 - 15 * (last.pages - 1)  # clamped to the last page
    # the GUI holds one page whatever the folder's size: the work per page is bounded by design
    assert all(len(folder.query(page=k).rows) <= 15 for k in (0, 100, 213))


def test_filter_words(tmp_path):
    f = parse_filter("ace-nbv failures views>=3 1000003", ["ace-nbv", "ace-nbv-no-nvs", "breyer-ig"])
    assert f.policies == {"ace-nbv"} and f.outcomes == {"failure"} and not f.problems  # exact name, not the ablation
    assert ("n_views", ">=", 3.0) in f.compares and ("seed", "=", 1000003.0) in f.compares
    g = parse_filter("nbv aborted errors frobnicate", ["ace-nbv", "breyer-ig"])
    assert g.policies == {"ace-nbv"} and g.outcomes == {"aborted", "error"}
    assert len(g.problems) == 1 and "'frobnicate'" in g.problems[0]


def test_the_folder_errors_name_the_file(tmp_path):
    with pytest.raises(EvalFolderError, match="no episodes.csv"):
        EvalFolder(tmp_path)
    (tmp_path / "episodes.csv").write_text("a,b\n1,2\n")
    with pytest.raises(EvalFolderError, match="not an acevis episodes.csv"):
        EvalFolder(tmp_path)


def test_a_real_evaluation_folder_finds_its_recordings(eval_dir):
    folder = EvalFolder(eval_dir)
    assert folder.policies == POLICIES and len(folder.rows) == 8
    assert folder.plots and "Evaluation results" in folder.table_md
    for r in folder.rows:  # --log failures: exactly the episodes that did not succeed are recorded
        assert (r.recording is not None) == (r.outcome != "success"), (r.policy, r.seed, r.outcome)
        if r.recording is not None:
            assert r.recording.name == "episode.mcap" and r.recording.parent.name == f"{r.policy}-seed{r.seed}"
    assert {r.policy for r in folder.same_seed(folder.rows[0])} == {"breyer-ig"}


def test_an_unrecorded_episode_is_rerun_with_logging_and_reproduces(eval_dir):
    from acevis.viewer.episodes import load_recording
    from acevis.viewer.rerun_episode import rerun

    folder = EvalFolder(eval_dir)
    row = next((r for r in folder.rows if r.recording is None), None)
    assert row is not None, "every episode failed: the fixture needs a success"
    # the source comes from config.json, imported because the user named it too (view --source)
    res = rerun(folder, row, policy_factory=policy_factory, trusted_source=SOURCE)
    assert res.same_outcome and res.same_views, res.describe(row)
    assert row.recording == eval_dir / "episodes" / row.folder_name / "episode.mcap"
    ep = load_recording(row.recording)
    assert ep.n_steps == row.n_views and ep.end.outcome.value == row.outcome
    assert ep.start.setup.seed == row.seed and ep.start.config["seed"] == row.seed
    again = EvalFolder(eval_dir)  # a new look at the folder finds it
    assert next(r for r in again.rows if (r.policy, r.seed) == (row.policy, row.seed)).recording is not None


def test_the_evaluation_tab_opens_rows_and_compares_two_policies(eval_dir):
    from acevis.viewer.app import ViewerApp

    folder = EvalFolder(eval_dir)
    app = ViewerApp([], port=free_port(), scorers=[untrained_model_scorer()], warm_up=False, evaluation=folder,
                    eval_factories={"policy_factory": policy_factory, "trusted_source": SOURCE})
    try:
        panel = app.evaluation.panel
        recorded = next(r for r in folder.rows if r.recording is not None)
        panel.filter.value = recorded.policy
        page = panel.page
        assert page.total == 4 and all(r.policy == recorded.policy for r in page.rows)
        shown = [b.label for b in panel.buttons if b.visible]
        assert len(shown) == 4 and all(lbl[2:].startswith(f"{recorded.policy} · ") for lbl in shown)
        assert any(lbl.startswith("▶ ") for lbl in shown)  # ▶ replays, ↻ re-runs first
        row = next(r for r in page.rows if r.recording is not None)
        panel.click(row, wait=True)
        assert app.episode is not None and app.episode.start.setup.seed == row.seed, panel.last_action
        assert app.episode.label.startswith(f"{row.policy} · seed {row.seed}")
        other = folder.same_seed(row)[0]  # recorded or not: the comparison re-runs what is missing
        panel.compare_with.value = f"{other.policy} ({other.outcome})"
        panel._in_background(panel._do_compare, wait=True)
        assert app.compare.active and app.compare.episode.start.policy == other.policy, panel.last_action
        app.set_step(1)  # linked sliders: the right-hand episode follows (clamped to its length)
        assert app.compare.step == min(1, app.compare.episode.n_steps - 1)
        assert app.scene.get_handle_by_name("/compare/tsdf_mesh/surface") is not None
    finally:
        app.close()


def _folder_naming(tmp_path, eval_dir, source: str):
    """A copy of ``eval_dir`` whose config.json names ``source`` (as a folder someone sent you could)."""
    import json
    import shutil

    dst = tmp_path / "sent"
    shutil.copytree(eval_dir, dst)
    cfg = json.loads((dst / "config.json").read_text())
    cfg["identity"]["source"] = source
    (dst / "config.json").write_text(json.dumps(cfg))
    return dst


def test_a_folder_never_chooses_code_to_run(tmp_path, eval_dir, monkeypatch):
    """config.json naming MODULE:FACTORY: the re-run is refused before anything is imported, unless
    the user passed that same source themselves."""
    from acevis.viewer.rerun_episode import RerunError, rerun

    mod = tmp_path / "planted_module.py"
    marker = tmp_path / "imported.txt"
    mod.write_text(f"open({str(marker)!r}, 'w').write('ran')\ndef factory():\n    raise SystemExit('ran')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sent = _folder_naming(tmp_path, eval_dir, "planted_module:factory")
    folder = EvalFolder(sent)
    row = next(r for r in folder.rows if r.recording is None)
    with pytest.raises(RerunError, match=r"names the source 'planted_module:factory', code to import.*--source"):
        rerun(folder, row, policy_factory=policy_factory)
    with pytest.raises(RerunError, match="code to import"):  # a different trusted source does not admit it
        rerun(folder, row, policy_factory=policy_factory, trusted_source=SOURCE)
    assert not marker.exists(), "the module named by the folder was imported"
    assert row.recording is None and not (sent / "episodes" / row.folder_name).exists()


def test_view_source_must_be_the_folders_own(eval_dir, tmp_path, capsys):
    from acevis.cli import main

    sent = _folder_naming(tmp_path, eval_dir, "os:abort")
    assert main(["view", str(sent), "--no-model", "--source", SOURCE]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is not the source the evaluation ran on ('os:abort')" in err[0], err
    assert main(["view", str(eval_dir), "--no-model", "--source", "no_such_module_xyz:f"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--source" in err[0] and "cannot import" in err[0], err


def test_a_hard_scene_evaluation_filters_by_family():
    """The committed Table-2 folder: every row knows its family from its seed; family words filter
    (several mean either), and the counts agree with the table rendered from the same rows."""
    from pathlib import Path

    from acevis.eval.families import rows_by_family
    from acevis.sim.hard_scenes import FAMILIES, family_of

    folder = EvalFolder(Path(__file__).resolve().parent.parent / "docs" / "results" / "table2")
    assert folder.families == list(FAMILIES)
    assert all(r.family == family_of("hard", r.seed) for r in folder.rows)
    shelf = folder.query("ace-nbv success shelf", page_size=1000)
    by_fam = rows_by_family([r.raw for r in folder.rows], "hard")
    want = sum(1 for r in by_fam["shelf"] if r["policy"] == "ace-nbv" and r["outcome"] == "success")
    assert shelf.total == want and not shelf.problems and {r.family for r in shelf.rows} == {"shelf"}
    two = folder.query("top-view corner tall-neighbours", page_size=1000)
    assert two.total == 120 and {r.family for r in two.rows} == {"corner", "tall-neighbours"}
    assert "families: shelf" in folder.query("attic").problems[0]


# -- the dashboard ----------------------------------------------------------------------------------

def test_the_dashboard_charts_are_the_evaluations_numbers(eval_dir):
    from acevis.eval.metrics import summarize
    from acevis.viewer.dashboard_charts import figures, t_max_of

    folder = EvalFolder(eval_dir)
    figs = dict(figures(folder))
    assert list(figs) == ["episodes", "rates", "k_views", "views"]
    sums = summarize([r.raw for r in folder.rows], t_max_of(folder), folder.policies)
    sr = next(t for t in figs["rates"].data if t.name == "SR")
    assert list(sr.x) == folder.policies and list(sr.y) == pytest.approx([100 * s.sr.value for s in sums])
    points = [(cd, y) for t in figs["episodes"].data for cd, y in zip(t.customdata, t.y, strict=True)]
    assert sorted(cd for cd, _ in points) == sorted(f"{r.policy} {r.seed}" for r in folder.rows)
    assert {t.name for t in figs["episodes"].data} == {r.outcome for r in folder.rows}
    assert "click" in figs["episodes"].data[0].hovertemplate and "seed" in figs["episodes"].data[0].text[0]


def test_every_plot_the_evaluation_wrote_is_shown_and_table_md_is_a_real_table(tmp_path, eval_dir):
    from acevis.viewer.dashboard_charts import other_plots
    from acevis.viewer.md_html import markdown_html, table_rows

    synthetic_csv(tmp_path / "episodes.csv", n_seeds=3, policies=("a", "b"))
    for name in ("rates.png", "threshold_sweep.png", "calibration.png"):
        (tmp_path / name).write_bytes(b"")
    assert [p.name for p in other_plots(EvalFolder(tmp_path))] == ["calibration.png", "threshold_sweep.png"]
    md = EvalFolder(eval_dir).table_md
    html = markdown_html(md)
    md_rows = sum(1 for line in md.splitlines() if line.startswith("|") and not set(line) <= set("|-: "))
    n_tables = html.count("<table")
    assert n_tables >= 2 and table_rows(html) == md_rows - n_tables  # one <tr> per markdown row
    assert "white-space:nowrap" in html and "<th" in html and "|" not in html.replace("&#x27;", "")


def test_the_dashboard_opens_an_episode_typed_or_clicked_and_makes_room_for_it(eval_dir):
    from acevis.viewer.app import ViewerApp
    from acevis.viewer.dashboard import find_row

    folder = EvalFolder(eval_dir)
    row = next(r for r in folder.rows if r.recording is not None)
    app = ViewerApp([], port=0, scorers=[], warm_up=False, evaluation=folder,
                    eval_factories={"policy_factory": policy_factory, "trusted_source": SOURCE})
    try:
        dash = app.evaluation.dashboard
        assert app.playback.play.visible is False and app.playback.step.visible is False  # no episode: no controls
        assert len(dash.charts) == 4 and dash.minimized is False
        dash.open_box.value = "nope 5"
        assert "no policy 'nope'" in dash.status.content and app.episode is None
        dash.open_box.value = f"{row.policy} 5"
        assert "no episode has seed 5: this evaluation's" in dash.status.content
        dash.open_box.value = f"{row.policy} {row.seed}"  # what a click on its point types
        assert wait_until(lambda: app.episode is not None and app.episode.start.setup.seed == row.seed, 120)
        assert wait_until(lambda: dash.minimized, 30) and dash.open_box.value == ""
        assert app.playback.play.visible is True
        dash.show()
        assert dash.minimized is False
        assert find_row(folder, f"row {row.index}") is row
    finally:
        app.close()


def test_with_an_episode_open_from_the_start_the_dashboard_waits_minimized(eval_dir):
    from browser import viewer_episode

    from acevis.viewer.app import ViewerApp

    with ViewerApp([viewer_episode(t_max=2)], port=0, scorers=[], warm_up=False, evaluation=EvalFolder(eval_dir)) as app:
        assert app.evaluation.dashboard.minimized and app.playback.play.visible
