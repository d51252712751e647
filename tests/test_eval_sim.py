"""`acevis eval` end to end on the SAPIEN scene (cheap single-view policies, small images):
same scenes per seed across policies, recordings of the logged episodes read back."""

from __future__ import annotations

import pytest

from acevis.config import config_to_dict
from acevis.core.loop import LoopConfig
from acevis.eval import EvalConfig, evaluate
from acevis.eval.store import read_rows


def sim_cfg(policies, episodes, log, log_format="mcap"):  # type: ignore[no-untyped-def]
    from acevis.sim.config import SimConfig

    return EvalConfig(policies=list(policies), episodes=episodes, workers=0, log=log, log_format=log_format,
                      loop=LoopConfig(),
                      source="sim", source_config=config_to_dict(SimConfig(width=160, height=120)))


@pytest.mark.sim
@pytest.mark.slow
def test_sim_evaluation_with_every_episode_recorded(tmp_path):
    import acevis.record as rec

    res = evaluate(sim_cfg(["initial-view", "top-view"], 2, "all", "both"), tmp_path, progress=False)
    rows = read_rows(tmp_path / "episodes.csv")
    assert len(rows) == 4 and len(res.new_rows) == 4 and all(r["outcome"] != "error" for r in rows)
    hashes = {}
    for r in rows:
        hashes.setdefault(r["seed"], set()).add((r["scene_hash"], r["target_bbox"]))
    assert all(len(h) == 1 for h in hashes.values()) and len({next(iter(h)) for h in hashes.values()}) == 2
    for r in rows:
        folder = tmp_path / "episodes" / f"{r['policy']}-seed{r['seed']}"
        assert r["recording"] == str(folder)
        assert (folder / "episode.rrd").stat().st_size > 0
        ep = rec.open(folder / "episode.mcap")
        assert len(ep.steps) == int(r["n_views"]) and ep.end is not None
        assert ep.end.outcome.value == r["outcome"] and ep.start.policy == r["policy"]
        assert ep.start.config["seed"] == int(r["seed"]) and ep.start.config["command"] == "eval"
    main_table = (tmp_path / "table.md").read_text().split("## k-views")[0]
    assert main_table.count("| initial-view | 2 |") == 1


@pytest.mark.sim
@pytest.mark.slow
def test_sim_evaluation_records_only_failures(tmp_path):
    import acevis.record as rec

    evaluate(sim_cfg(["top-view"], 3, "failures", "mcap"), tmp_path, progress=False, report=False)
    rows = read_rows(tmp_path / "episodes.csv")
    assert len(rows) == 3
    for r in rows:
        folder = tmp_path / "episodes" / f"top-view-seed{r['seed']}"
        if r["outcome"] == "success":
            assert not folder.exists() and r["recording"] == ""
        else:
            assert len(rec.open(folder / "episode.mcap").steps) == int(r["n_views"])
            assert not (folder / "episode.rrd").exists()  # --log-format mcap
