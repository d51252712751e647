"""episodes.csv read back: a damaged or edited row is named (line, field), never counted, never
blamed on another configuration; rows outside the evaluation's policies and seeds are refused."""

from __future__ import annotations

import json

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st


def _csv_with(tmp_path, rows):  # type: ignore[no-untyped-def]
    from acevis.eval.store import EpisodeStore

    p = tmp_path / "episodes.csv"
    p.unlink(missing_ok=True)
    with EpisodeStore(p) as st:
        for r in rows:
            st.append(r)
    return p


def _row(policy="top-view", seed=1000000, outcome="success"):  # type: ignore[no-untyped-def]
    return {"policy": policy, "seed": seed, "episode": 0, "outcome": outcome, "success": outcome == "success",
            "n_views": 1, "best_quality": 0.9, "config_hash": "abc"}


def test_a_duplicated_row_is_named_not_counted(tmp_path):
    from acevis.eval.store import EpisodeStoreError, read_rows

    p = _csv_with(tmp_path, [_row(seed=1000000), _row(seed=1000001), _row(seed=1000000, outcome="failure")])
    with pytest.raises(EpisodeStoreError, match=r"line 4 repeats top-view seed 1000000 \(first on line 2\)"):
        read_rows(p)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.sampled_from(["seed", "outcome", "n_views", "success", "best_quality", "planning_time"]),
       st.text(alphabet="abcxyz-.;é ", min_size=1, max_size=8))
def test_a_bad_value_names_its_line_and_field(tmp_path, field, junk):
    from acevis.eval.store import EpisodeStoreError, read_rows

    p = _csv_with(tmp_path, [_row(seed=1000000), _row(seed=1000001)])
    lines = p.read_text().splitlines()
    header = lines[0].split(",")
    cells = lines[2].split(",")
    cells[header.index(field)] = junk.replace(",", "")
    p.write_text("\n".join(lines[:2] + [",".join(cells)]) + "\n")
    try:
        float(junk)
        numeric = True
    except ValueError:
        numeric = False
    if numeric and field in ("best_quality", "planning_time"):
        return  # a number where a number goes
    with pytest.raises(EpisodeStoreError, match=rf"line 3 .*{field}"):
        read_rows(p)


def test_a_row_cut_short_is_called_cut_not_another_configuration(tmp_path):
    from acevis.eval.store import EpisodeStoreError, read_rows

    p = _csv_with(tmp_path, [_row(seed=1000000), _row(seed=1000001)])
    lines = p.read_text().splitlines()
    p.write_text("\n".join(lines[:2] + [",".join(lines[2].split(",")[:8])]) + "\n")
    with pytest.raises(EpisodeStoreError, match=r"line 3 has 8 of \d+ fields \(cut short\)"):
        read_rows(p)


def test_rows_outside_the_evaluation_are_refused(tmp_path):
    from acevis.eval.store import EpisodeStoreError, check_against_config, read_rows

    saved = {"policies": ["top-view"], "episodes": 2, "seed_base": 1000000}
    ok = _csv_with(tmp_path, [_row(seed=1000000), _row(seed=1000001)])
    check_against_config(read_rows(ok), ok, saved)
    foreign = _csv_with(tmp_path, [_row(seed=1000000), _row(seed=7)])
    with pytest.raises(EpisodeStoreError, match=r"line 3: seed 7 is outside this evaluation's seeds 1000000\.\.1000001"):
        check_against_config(read_rows(foreign), foreign, saved)
    other = _csv_with(tmp_path, [_row(policy="breyer-ig")])
    with pytest.raises(EpisodeStoreError, match=r"line 2: policy 'breyer-ig' is not one of"):
        check_against_config(read_rows(other), other, saved)


def test_every_published_episodes_csv_reads_back_clean():
    from pathlib import Path

    from acevis.eval.store import check_against_config, read_rows

    root = Path(__file__).resolve().parent.parent / "docs" / "results"
    found = 0
    for p in sorted(root.rglob("episodes.csv")):
        cfg = p.parent / "config.json"
        saved = json.loads(cfg.read_text()) if cfg.exists() else None
        check_against_config(read_rows(p), p, saved)
        found += 1
    assert found >= 1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sampled_from(["a", "b", "c"]), min_size=1, max_size=3, unique=True), st.integers(0, 12),
       st.sets(st.tuples(st.sampled_from(["a", "b", "c", "z"]), st.integers(995, 1015))), st.integers(0, 40))
def test_missing_tasks_are_the_list_they_replace(policies, episodes, done, n_first):
    """The lazy task sequence equals the list it replaced (seed order, every policy of a seed first),
    its length is counted, and first/after split it without overlap."""
    from acevis.eval.runner import MissingTasks

    base = 1000
    wanted = [(p, base + i, i) for i in range(episodes) for p in policies]
    listed = [t for t in wanted if (t[0], t[1]) not in done]
    lazy = MissingTasks(tuple(policies), base, episodes, frozenset(done))
    assert len(lazy) == len(listed) and bool(lazy) == bool(listed)
    assert [(t.policy, t.seed, t.episode) for t in lazy] == listed
    head, tail = lazy.first(n_first), lazy.after(min(n_first, len(lazy)))
    assert [(t.policy, t.seed) for t in head] + [(t.policy, t.seed) for t in tail] == [(p, s) for p, s, _ in listed]
    assert len(head) == min(n_first, len(listed)) and len(tail) == len(listed) - len(head)


def test_a_billion_episodes_cost_no_memory_up_front():
    import tracemalloc

    from acevis.eval.runner import MissingTasks

    tracemalloc.start()
    lazy = MissingTasks(("top-view", "breyer-ig"), 1000000, 1_000_000_000, frozenset({("top-view", 1000000)}))
    n = len(lazy)
    first = next(iter(lazy))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert n == 2_000_000_000 - 1 and (first.policy, first.seed) == ("breyer-ig", 1000000)
    assert peak < 1_000_000
